"""What every collector kind shares about its worker processes: the error a dead or silent
worker becomes, the torch thread count of one worker, and a bounded stop of processes.

`cramp.training.collectors` (local collectors, the dispatch), `cramp.training.ray_collection`
and `cramp.training.distributed_collection` all import these from here, so the remote
collectors never import the module that builds them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

__all__ = ["CollectorWorkerError", "stop_processes", "worker_threads"]


class CollectorWorkerError(RuntimeError):
    """A collector worker process died or stopped answering; the message names it."""


def worker_threads(col) -> int:
    """Torch threads of one collector worker: the whole part of ``collector.worker_num_cpus``
    (Ray's CPU request per actor), at least 1."""
    cpus = col.worker_num_cpus
    return max(1, int(cpus)) if isinstance(cpus, (int, float)) and math.isfinite(cpus) else 1


def stop_processes(procs: Sequence, join_s: float = 5.0, kill_s: float = 2.0) -> None:
    """Stop ``procs`` (``multiprocessing.Process``) within about ``join_s + kill_s`` seconds:
    terminate the live ones, join each until the first deadline, kill what is left and join
    until the second. Never ``close()`` a live process (that raises) nor join without a bound."""
    alive = [p for p in procs if not getattr(p, "_closed", False) and p.is_alive()]
    for stop, wait_s in (("terminate", join_s), ("kill", kill_s)):
        for proc in alive:
            try:
                getattr(proc, stop)()
            except (OSError, ValueError):
                pass
        deadline = time.monotonic() + wait_s
        for proc in alive:
            proc.join(timeout=max(0.0, deadline - time.monotonic()))
        alive = [p for p in alive if p.is_alive()]
