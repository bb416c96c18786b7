"""How many threads torch uses while a policy plays: one per process unless asked otherwise.

A policy step is a few small kernels (convolutions of 10x10 windows, one LSTM step, tiny
matrix products). Splitting them over intra-op threads gains little even on an idle machine,
and on a busy one the threads wait for each other and for the other processes: the same
8-agent episode took 1.4-1.6 s with one thread and 2.5-48 s with two on a loaded 2-core box
(docs/performance.md, "Policy inference"). So every inference entry point sets the count
deliberately: ``cramp.solve(planner="policy")`` / `cramp.policy.solve_with_policy`, the
evaluation runner (``python -m cramp.evaluate``) and its worker processes, and
``python -m cramp.bench policy``.

The count is `DEFAULT_THREADS` (1). ``CRAMP_TORCH_THREADS=<n>`` in the environment overrides
it for all of them, and `solve_with_policy` / `cramp.evaluation.runner.evaluate` also take
``threads=`` (which wins over the variable). Library calls restore the caller's setting when
they return (`torch_threads` is a context manager); the command-line entry points set it for
the whole process.
"""

from __future__ import annotations

import contextlib
import numbers
import os
from collections.abc import Iterator

import torch

__all__ = ["DEFAULT_THREADS", "THREADS_ENV", "inference_threads", "torch_threads"]

THREADS_ENV = "CRAMP_TORCH_THREADS"
DEFAULT_THREADS = 1


def inference_threads(threads: int | None = None) -> int:
    """The torch thread count for inference: ``threads`` if given, else ``CRAMP_TORCH_THREADS``,
    else `DEFAULT_THREADS`. ``ValueError`` naming the source for anything but an integer >= 1."""
    source = "argument 'threads'"
    value: object = threads
    if threads is None:
        raw = os.environ.get(THREADS_ENV, "").strip()
        if not raw:
            return DEFAULT_THREADS
        source = f"environment variable {THREADS_ENV}"
        try:
            value = int(raw)
        except ValueError:
            value = raw
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < 1:
        raise ValueError(f"{source} must be an integer >= 1, got {value!r}")
    return int(value)


@contextlib.contextmanager
def torch_threads(threads: int | None = None) -> Iterator[int]:
    """Run the block with `inference_threads(threads)` torch intra-op threads, then restore the
    previous count. Yields the count in use."""
    count = inference_threads(threads)
    before = torch.get_num_threads()
    if before != count:
        torch.set_num_threads(count)
    try:
        yield count
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
