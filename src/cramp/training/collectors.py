"""TorchRL collectors for training (issue 4, "Collectors"; notes 2.6, pitfalls 2, 10-14, 18).

``sync``: ``MultiSyncCollector`` (A2C: every batch holds all workers' envs, stacked);
``async``: ``MultiAsyncCollector`` (A3C flavour: each batch comes from whichever worker is
ready, so the learner never waits for the slowest one); ``single``: one in-process
``Collector`` (debugging, profiling, bit-exact resume); ``ray`` (TorchRL ``RayCollector``,
:mod:`cramp.training.ray_collection`) and ``distributed`` (TorchRL ``DistributedCollector`` over
torch.distributed, :mod:`cramp.training.distributed_collection`) scale out to many machines
(issue 7). The remote kinds end the collection policy with a
:class:`~cramp.training.provenance.PolicyVersionTag`, so their frames carry the worker id and
the policy version (docs/scaling.md).

A collector worker that dies makes TorchRL raise within about a second; :func:`next_batch`
turns that into :class:`CollectorWorkerError` naming the worker. A worker that hangs is caught
after ``timeout_s`` (TorchRL's idle counter, set per run).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator

import numpy as np
from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector

from cramp.training.config import TrainConfig
from cramp.training.environment import env_factory


class CollectorWorkerError(RuntimeError):
    """A collector worker process died or stopped answering; the message names it."""


def derive_seed(base: int, *tags: int | str) -> int:
    """An independent 31-bit seed for the stream named by ``tags`` under ``base``."""
    words = [int(base)] + [
        int.from_bytes(t.encode(), "little") % 2**32 if isinstance(t, str) else int(t)
        for t in tags
    ]
    return int(np.random.SeedSequence(words).generate_state(1)[0] % 2**31)


def _set_idle_timeout(seconds: float) -> None:
    # TorchRL polls its worker queue every _TIMEOUT (1 s) and gives up after _MAX_IDLE_COUNT
    # polls; the default is int64-max (wait forever). The value is read at call time from each
    # collector module's globals, so a per-run bound can be set here.
    from torchrl.collectors import _constants, _multi_async, _multi_sync

    count = max(1, int(np.ceil(seconds / _constants._TIMEOUT)))
    _multi_sync._MAX_IDLE_COUNT = count
    _multi_async._MAX_IDLE_COUNT = count


def build_collector(
    cfg: TrainConfig, policy: Callable, epoch: int
) -> Collector | MultiSyncCollector | MultiAsyncCollector:
    """The collector of ``cfg.collector.kind`` for ``policy``.

    ``epoch`` enters the env seeds: a resumed run (epoch = iterations done) starts fresh
    episodes from new, reproducible instance streams instead of replaying the first ones.
    For ``ray``/``distributed`` it is also the first policy version (iterations done).
    """
    col = cfg.collector
    if col.kind in ("ray", "distributed"):
        return _build_remote_collector(cfg, policy, epoch)
    common = dict(
        total_frames=-1,
        reset_at_each_iter=col.reset_each_batch,
        auto_register_policy_transforms=False,
        device=cfg.device,
        storing_device="cpu",
    )
    if col.kind == "single":
        make = _worker_env_factories(cfg, epoch, num_workers=1)[0]
        return Collector(make, policy, frames_per_batch=col.frames_per_batch, **common)
    _set_idle_timeout(col.timeout_s)
    makers = _worker_env_factories(cfg, epoch)
    if col.kind == "sync":
        return MultiSyncCollector(
            makers, policy, frames_per_batch=col.frames_per_batch, cat_results="stack", **common
        )
    per_worker = col.envs_per_worker * col.steps_per_batch
    return MultiAsyncCollector(makers, policy, frames_per_batch=per_worker, **common)


def _worker_env_factories(
    cfg: TrainConfig, epoch: int, num_workers: int | None = None
) -> list[Callable]:
    """One env factory per worker (``collector.num_workers`` unless given), each with its own
    seed stream ``derive_seed(seed, "env", worker, epoch)``."""
    col = cfg.collector
    count = col.num_workers if num_workers is None else num_workers
    return [
        env_factory(
            cfg.env, cfg.model, col.envs_per_worker, derive_seed(cfg.seed, "env", w, epoch),
            cfg.expert,
        )
        for w in range(count)
    ]


def _build_remote_collector(cfg: TrainConfig, policy: Callable, epoch: int):
    from tensordict.nn import TensorDictSequential

    from cramp.training.provenance import PolicyVersionTag

    col = cfg.collector
    tag = PolicyVersionTag(version=epoch)
    tagged = TensorDictSequential(policy, tag)
    makers = _worker_env_factories(cfg, epoch)
    if col.kind == "ray":
        from cramp.training.ray_collection import build_ray_collector

        return build_ray_collector(col, makers, tagged, tag, cfg.device)
    from cramp.training.distributed_collection import build_distributed_collector

    return build_distributed_collector(col, makers, tagged, tag, cfg.device)


_FAILED = re.compile(r"worker (\d+) \(exit code (-?\d+)\)")


def next_batch(iterator: Iterator[TensorDictBase], kind: str) -> TensorDictBase:
    """The next batch; a dead or hung worker becomes :class:`CollectorWorkerError`."""
    try:
        return next(iterator)
    except RuntimeError as err:
        text = str(err)
        match = _FAILED.search(text)
        if match:
            worker, code = match.groups()
            raise CollectorWorkerError(
                f"collector worker {worker} ({kind} collector) died with exit code {code}; "
                "the run stops, the last checkpoint is unchanged"
            ) from err
        if "Failed to gather all collector output" in text:
            raise CollectorWorkerError(
                f"a {kind} collector worker sent nothing within collector.timeout_s; "
                "the run stops, the last checkpoint is unchanged"
            ) from err
        raise


def sequences(batch: TensorDictBase) -> TensorDictBase:
    """``[..., T]`` batch as ``[S, T]`` whole sequences (time stays last and contiguous)."""
    return batch.reshape(-1, batch.shape[-1])
