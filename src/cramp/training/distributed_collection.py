"""``collector=distributed``: TorchRL's ``DistributedCollector`` over torch.distributed
(docs/scaling.md).

For clusters without Ray. The learner is rank 0; each worker is a rank that runs a TorchRL
``Collector`` over one batched cramp env and sends its rollouts to rank 0 as tensors (gloo).
Weights go out through TorchRL's ``DistributedWeightSyncScheme`` after every learner update
(``update_interval=1``), carrying the :class:`~cramp.training.provenance.PolicyVersionTag`.

Launchers (``collector.dist_launcher``):

* ``local``: worker ranks are processes on this machine, rendezvous on ``localhost``
  (for tests and single-machine runs);
* ``submitit``: each worker rank is a SLURM job submitted with submitit
  (``collector.slurm_*`` fields; see ``launch/distributed/`` and docs/scaling.md). The
  rendezvous address is this host's name as resolved by ``socket.gethostbyname``.

Failures: a worker that dies closes its gloo connection and the next receive fails; that
becomes :class:`~cramp.training.collectors.CollectorWorkerError` naming the dead worker(s).
A worker that hangs while staying connected is *not* timed out by TorchRL's receive loop;
``collector.timeout_s`` bounds only the Ray and local collectors (docs/scaling.md).
"""

from __future__ import annotations

import functools
import signal
import socket
from collections.abc import Callable, Iterator
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.collectors.distributed import DistributedCollector

from cramp.training.config import CollectorConfig
from cramp.training.provenance import PolicyVersionTag, stamp_batch
from cramp.training.workers import CollectorWorkerError, stop_processes, worker_threads

# TorchRL's loop runs until this many frames; the learner decides when to stop.
_UNBOUNDED_FRAMES = 2**62


def _rank_env(make_env: Callable, num_threads: int = 1):
    # Inside a worker rank: Ctrl-C is for the learner (checkpoint, then an orderly shutdown).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(num_threads)  # collectors.worker_threads: 1 per worker by default
    return make_env()


def free_port_pair(host: str = "127.0.0.1") -> int:
    """A port P such that P and P+1 (TorchRL's store) were free on ``host`` just now."""
    for _ in range(64):
        with socket.socket() as first:
            first.bind((host, 0))
            port = first.getsockname()[1]
            if port >= 65535:
                continue
            with socket.socket() as second:
                try:
                    second.bind((host, port + 1))
                except OSError:
                    continue
            return port
    raise OSError(f"no two consecutive free TCP ports found on {host}")


class CrampDistributedCollector(DistributedCollector):
    """``DistributedCollector`` that stamps worker id and policy staleness on every batch and
    turns a lost worker into :class:`~cramp.training.collectors.CollectorWorkerError`."""

    def __init__(self, *args, version_tag: PolicyVersionTag, **kwargs) -> None:
        self.version_tag = version_tag
        self._ready_worker: int | None = None
        super().__init__(*args, **kwargs)

    def _next_async(self, total_frames, trackers):
        data, total_frames, ready = super()._next_async(total_frames, trackers)
        self._ready_worker = ready
        return data, total_frames, ready

    def _dead_workers(self) -> list[str]:
        dead = []
        for index, job in enumerate(getattr(self, "jobs", [])):
            if hasattr(job, "is_alive") and not job.is_alive():
                dead.append(f"{index} (exit code {job.exitcode})")
            elif hasattr(job, "done") and job.done():
                dead.append(f"{index} (SLURM job {job.job_id}, state {job.state})")
        return dead

    def iterator(self) -> Iterator[TensorDictBase]:
        inner = super().iterator()
        while True:
            try:
                batch = next(inner)
            except RuntimeError as err:
                dead = self._dead_workers()
                who = ", ".join(dead) if dead else "unknown (connection lost)"
                raise CollectorWorkerError(
                    f"distributed collector worker(s) {who} failed: {str(err).splitlines()[0]}; "
                    "the run stops, the last checkpoint is unchanged"
                ) from err
            if self._sync:
                ids = torch.arange(self.num_workers)
            else:
                ids = torch.tensor(self._ready_worker)
            stamp_batch(batch, ids, self.version_tag.version)
            yield batch
            # The learner has updated; TorchRL sends the weights when ``inner`` resumes.
            self.version_tag.bump()

    def shutdown(self, timeout: float | None = None) -> None:
        if self._dead_workers():
            # The dead rank cannot acknowledge a shutdown; stop the others and drop the group.
            jobs = list(getattr(self, "jobs", []))
            # Local ranks: terminate, join with a bound, kill what is left (never an open wait).
            stop_processes([job for job in jobs if hasattr(job, "terminate")])
            for job in jobs:
                if hasattr(job, "cancel") and not job.done():
                    job.cancel(check=False)
            if torch.distributed.is_initialized():
                torch.distributed.destroy_process_group()
            self._shutdown = True
            return
        super().shutdown(timeout=timeout)


def build_distributed_collector(
    col: CollectorConfig,
    make_envs: list[Callable],
    policy: torch.nn.Module,
    version_tag: PolicyVersionTag,
    device: str,
) -> CrampDistributedCollector:
    """``num_workers`` torch.distributed worker ranks, rank ``w+1`` building ``make_envs[w]``."""
    local = col.dist_launcher == "local"
    port = col.dist_port or free_port_pair("127.0.0.1" if local else "")
    per_worker = col.envs_per_worker * col.steps_per_batch
    sync = col.mode == "sync"
    slurm: dict[str, Any] = {
        "timeout_min": col.slurm_timeout_min,
        "slurm_cpus_per_task": col.slurm_cpus_per_task,
        "slurm_gpus_per_node": col.slurm_gpus_per_node,
    }
    if col.slurm_partition:
        slurm["slurm_partition"] = col.slurm_partition
    threads = worker_threads(col)
    return CrampDistributedCollector(
        [functools.partial(_rank_env, make, threads) for make in make_envs],
        policy,
        version_tag=version_tag,
        frames_per_batch=per_worker * (len(make_envs) if sync else 1),
        total_frames=_UNBOUNDED_FRAMES,
        sync=sync,
        collector_class=Collector,
        collector_kwargs={"auto_register_policy_transforms": False, "storing_device": "cpu"},
        reset_at_each_iter=col.reset_each_batch,
        device=device,
        backend=col.dist_backend,
        launcher="mp" if local else "submitit",
        tcp_port=port,
        update_interval=1,
        slurm_kwargs=slurm,
    )
