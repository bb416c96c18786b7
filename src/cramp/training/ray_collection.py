"""``collector=ray``: collection in Ray actors with TorchRL's ``RayCollector`` (issue 7).

Each worker is one Ray actor holding a TorchRL ``Collector`` over one batched cramp env
(``envs_per_worker`` instances) and a copy of the collection policy. Weights reach the actors
through TorchRL's weight-sync scheme (``RayWeightSyncScheme``) after every learner update;
the policy's :class:`~cramp.training.provenance.PolicyVersionTag` travels with them, so every
frame names the weights it was acted with (docs/scaling.md).

Ray runtime: with ``collector.ray_address`` null cramp starts a private local instance whose
node address is 127.0.0.1, with the dashboard (and with it Ray's job-submission API, which runs
arbitrary code for whoever reaches it) off unless ``collector.ray_dashboard=true``, and shuts it
down when the collector is shut down. With an address it joins that cluster and leaves it
running, killing only its own actors.

Failures: a worker actor that dies, or whose env raises, ends the run at once with
:class:`~cramp.training.collectors.CollectorWorkerError` naming the worker (no restart: an
on-policy learner would otherwise mix batches of two actor generations; ``resume`` continues
from the last checkpoint). A worker silent for ``collector.timeout_s`` ends it the same way.
"""

from __future__ import annotations

import functools
import math
import os
import signal
from collections.abc import Callable, Iterator

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.collectors.distributed import RayCollector

from cramp.training.config import CollectorConfig, ConfigError
from cramp.training.provenance import PolicyVersionTag, stamp_batch

RAY_NAMESPACE = "cramp"
LOOPBACK = "127.0.0.1"


def _actor_env(make_env: Callable, num_threads: int):
    # Runs inside the Ray actor. Ctrl-C reaches every process of the terminal's process group;
    # only the learner reacts to it (checkpoint, then an orderly shutdown of the actors).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(num_threads)
    return make_env()


def ray_init_kwargs(col: CollectorConfig) -> dict:
    """The ``ray.init`` arguments for ``col``: join ``ray_address`` or start a private local
    instance on loopback, sized so that ``num_workers`` actors fit on this machine."""
    common = {"namespace": RAY_NAMESPACE, "log_to_driver": True, "configure_logging": False}
    if col.ray_address is not None:
        return {"address": col.ray_address, **common}
    wanted_cpus = math.ceil(col.num_workers * col.worker_num_cpus)
    wanted_gpus = math.ceil(col.num_workers * col.worker_num_gpus)
    return {
        "address": "local",
        # Logical CPUs: at least the machine's cores, more if the workers ask for more (they
        # then share cores, as local worker processes would).
        "num_cpus": max(os.cpu_count() or 1, wanted_cpus, 1),
        **({"num_gpus": wanted_gpus} if wanted_gpus else {}),
        "include_dashboard": bool(col.ray_dashboard),
        "dashboard_host": LOOPBACK,
        "_node_ip_address": LOOPBACK,
        **common,
    }


def start_ray(col: CollectorConfig) -> bool:
    """Initialise Ray for ``col``; returns whether cramp started (and so must stop) it."""
    import ray

    if ray.is_initialized():
        return False
    # No usage reports leave the machine from a run cramp starts.
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(**ray_init_kwargs(col))
    return col.ray_address is None


def _check_resources(col: CollectorConfig) -> None:
    import ray

    have = ray.cluster_resources()
    problems = []
    for name, per_worker, field in (
        ("CPU", col.worker_num_cpus, "worker_num_cpus"),
        ("GPU", col.worker_num_gpus, "worker_num_gpus"),
    ):
        wanted = col.num_workers * per_worker
        if wanted > have.get(name, 0.0) + 1e-9:
            problems.append(
                f"collector.{field}: {col.num_workers} workers x {per_worker} {name} = {wanted} "
                f"but the Ray cluster has {have.get(name, 0.0)} {name} (actors would never start)"
            )
    if problems:
        raise ConfigError(problems)


class CrampRayCollector(RayCollector):
    """TorchRL's ``RayCollector`` with bounded waits, worker/version provenance on every frame,
    and errors that name the failed worker. ``sync``: each batch stacks one rollout of every
    worker (``[W, B, T]``); otherwise each batch is one worker's ``[B, T]``, first ready first
    served, and only that worker gets the new weights before it continues."""

    def __init__(
        self, *args, version_tag: PolicyVersionTag, timeout_s: float, owns_ray: bool, **kwargs
    ) -> None:
        self.version_tag = version_tag
        self.timeout_s = float(timeout_s)
        self.owns_ray = owns_ray
        super().__init__(*args, **kwargs)

    # -- errors ---------------------------------------------------------------------------
    def _worker_error(self, index: int, err: BaseException) -> Exception:
        from cramp.training.collectors import CollectorWorkerError

        actor = self.remote_collectors[index] if index < len(self.remote_collectors) else None
        actor_id = actor._actor_id.hex() if actor is not None else "?"
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return CollectorWorkerError(
            f"ray collector worker {index} (actor {actor_id}) failed: "
            f"{type(err).__name__}: {first_line}; the run stops, the last checkpoint is unchanged"
        )

    def _silent_error(self, indices: list[int]) -> Exception:
        from cramp.training.collectors import CollectorWorkerError

        return CollectorWorkerError(
            f"ray collector worker(s) {sorted(indices)} sent nothing within "
            f"collector.timeout_s={self.timeout_s:g} s; the run stops, the last checkpoint is "
            "unchanged"
        )

    def _fetch(self, ref, index: int) -> TensorDictBase:
        import ray

        try:
            return ray.get(ref)
        except (ray.exceptions.RayError, OSError) as err:
            raise self._worker_error(index, err) from err

    def _wait_one(self, pending: dict) -> tuple:
        import ray

        ready, _ = ray.wait(list(pending), num_returns=1, timeout=self.timeout_s)
        if not ready:
            raise self._silent_error(list(pending.values()))
        return ready[0], pending.pop(ready[0])

    # -- iteration ------------------------------------------------------------------------
    def iterator(self) -> Iterator[TensorDictBase]:
        if not self._weight_sync_initialized:
            self.update_policy_weights_()
        workers = self.remote_collectors
        if self._sync:
            while True:
                pending = {w.next.remote(): i for i, w in enumerate(workers)}
                parts: dict[int, TensorDictBase] = {}
                while pending:  # fetch as they come: a dead worker is reported at once
                    ref, index = self._wait_one(pending)
                    parts[index] = self._fetch(ref, index)
                batch = torch.stack([parts[i] for i in range(len(workers))])
                stamp_batch(batch, torch.arange(len(workers)), self.version_tag.version)
                yield batch
                # Back here the learner has updated on the batch: publish the new weights.
                self.version_tag.bump()
                self.update_policy_weights_()
        else:
            pending = {w.next.remote(): i for i, w in enumerate(workers)}
            while True:
                ref, index = self._wait_one(pending)
                batch = self._fetch(ref, index)
                stamp_batch(batch, torch.tensor(index), self.version_tag.version)
                yield batch
                self.version_tag.bump()
                self.update_policy_weights_(worker_ids=index)
                pending[workers[index].next.remote()] = index

    def shutdown(self, timeout: float | None = None, shutdown_ray: bool = False) -> None:
        """Kill this collector's actors; stop Ray too when cramp started it."""
        import ray

        try:
            if ray.is_initialized():
                super().shutdown(timeout=timeout, shutdown_ray=False)
        finally:
            if (self.owns_ray or shutdown_ray) and ray.is_initialized():
                ray.shutdown()


def build_ray_collector(
    col: CollectorConfig,
    make_envs: list[Callable],
    policy: torch.nn.Module,
    version_tag: PolicyVersionTag,
    device: str,
) -> CrampRayCollector:
    """``num_workers`` Ray actors, worker ``w`` building its env with ``make_envs[w]``."""
    owns = start_ray(col)
    try:
        _check_resources(col)
        threads = max(1, int(col.worker_num_cpus))
        remote = {
            "num_cpus": col.worker_num_cpus,
            "num_gpus": col.worker_num_gpus,
            "memory": int(col.worker_memory_gb * 1024**3),
            "max_restarts": 0,  # fail fast: see the module docstring
        }
        per_worker = col.envs_per_worker * col.steps_per_batch
        sync = col.mode == "sync"
        return CrampRayCollector(
            [functools.partial(_actor_env, make, threads) for make in make_envs],
            policy,
            version_tag=version_tag,
            timeout_s=col.timeout_s,
            owns_ray=owns,
            frames_per_batch=per_worker * (len(make_envs) if sync else 1),
            total_frames=-1,
            sync=sync,
            collector_class=Collector,
            collector_kwargs={
                "auto_register_policy_transforms": False,
                "storing_device": "cpu",
            },
            remote_configs=remote,
            reset_at_each_iter=col.reset_each_batch,
            device=device,
        )
    except BaseException:
        if owns:
            import ray

            ray.shutdown()
        raise
