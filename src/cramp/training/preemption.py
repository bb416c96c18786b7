"""Checkpoint first, then requeue: the trainer's side of submitit's requeue (docs/sweeps.md).

Inside a submitit job (``SUBMITIT_EXECUTOR`` is set), submitit installs a handler for its
preemption signal (``SUBMITIT_PREEMPT_SIGNAL``, default USR2). SLURM sends that signal
``signal_delay_s`` seconds before the time limit. The handler pickles the job, requeues it and
exits at once, wherever the program happens to be. Work done since the last periodic checkpoint
would be lost that way. So the trainer takes the signal over while it runs: the signal only
stops the loop at the next iteration boundary, where the final checkpoint is written. After
that, `hand_over` re-raises the signal to submitit's own handler, which requeues the job. The
requeued job starts again in the same run directory and resumes from that checkpoint.
"""

from __future__ import annotations

import os
import signal

__all__ = ["hand_over", "requeue_signal"]


def requeue_signal() -> signal.Signals | None:
    """submitit's preemption signal when this process runs as a submitit job, else None."""
    if not os.environ.get("SUBMITIT_EXECUTOR"):
        return None
    name = os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2").upper()
    value = getattr(signal, name if name.startswith("SIG") else f"SIG{name}", None)
    return signal.Signals(value) if value is not None else None


def hand_over(reason: str | None) -> None:
    """Re-raise the requeue signal if it is what stopped the run (``reason`` is the signal
    name the stop flag recorded). By then the trainer's handlers have been restored, so
    submitit's handler requeues the job (and exits the process)."""
    sig = requeue_signal()
    if sig is not None and reason == sig.name:
        signal.raise_signal(sig)
