"""Schemas of the run's Hydra groups: ``env``, ``expert``, ``collector``, ``optim``, ``logger``,
``checkpoint`` and ``eval`` (the ``pretrain`` group is :mod:`cramp.training.pretrain_config`,
the ``curriculum`` group :mod:`cramp.training.curriculum_config`).

Each dataclass holds one group's fields and its own range checks (``problems()``, one message
per bad field). The values, defaults included, live only in ``conf/<group>/<option>.yaml``;
:func:`cramp.training.config.build_config` fills these from the composed tree and adds the
checks that span groups.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from cramp.envs.config import EnvConfig
from cramp.experts.registry import planners
from cramp.training.config_convert import is_int, is_number

__all__ = [
    "COLLECTION_MODES",
    "COLLECTOR_KINDS",
    "DIST_BACKENDS",
    "DIST_LAUNCHERS",
    "EXPERT_PLANNERS",
    "LR_SCHEDULES",
    "OPTIMIZERS",
    "CheckpointConfig",
    "CollectorConfig",
    "EvalConfig",
    "ExpertConfig",
    "LoggerConfig",
    "OptimConfig",
    "TrainEnvConfig",
]

COLLECTOR_KINDS = ("sync", "async", "single", "ray", "distributed")
COLLECTION_MODES = ("sync", "async")
DIST_LAUNCHERS = ("local", "submitit")
DIST_BACKENDS = ("gloo", "nccl")
OPTIMIZERS = ("adam", "nadam")
LR_SCHEDULES = ("constant", "linear", "cosine")
EXPERT_PLANNERS = planners("centralised")
"""The experts a demonstration can come from: the registered centralised planners
(cramp.experts.registry), in registration order (``odrmstar``, ``lacam``)."""


@dataclass
class TrainEnvConfig(EnvConfig):
    """The env rules plus the random-instance distribution training samples from (Paper III-A).

    ``size``: side of the square map; ``density``: obstacle density; ``num_agents``: agents per
    env. Every episode draws a fresh random instance with these parameters.
    """

    size: int = 10
    density: float = 0.1
    num_agents: int = 4
    # Training episodes are cut at 64 steps on the laptop default (a 10x10 episode needs ~15):
    # failing RL episodes then turn over 4x faster than at the paper's 256, so more episodes
    # (and demonstrations) fit in a batch. Evaluation keeps its own cap (eval.max_steps).
    max_steps: int = 64

    def problems(self) -> list[str]:
        out = super().problems()
        if not is_int(self.size) or self.size < 2:
            out.append(f"size must be an integer >= 2, got {self.size!r}")
        if not is_number(self.density) or not 0.0 <= self.density < 1.0:
            out.append(f"density must be in [0, 1), got {self.density!r}")
        if not is_int(self.num_agents) or self.num_agents < 1:
            out.append(f"num_agents must be an integer >= 1, got {self.num_agents!r}")
        elif is_int(self.size) and is_number(self.density) and 0 <= self.density < 1:
            free = int(round(self.size * self.size * (1.0 - self.density)))
            if self.num_agents > free // 2:
                out.append(
                    f"num_agents ({self.num_agents}) does not fit a {self.size}x{self.size} map "
                    f"at density {self.density} (about {free} free cells, each agent needs a "
                    "start and a goal cell)"
                )
        return out

    def rules(self) -> EnvConfig:
        """The plain :class:`EnvConfig` part (what the simulator takes)."""
        names = [f.name for f in dataclasses.fields(EnvConfig)]
        return EnvConfig(**{name: getattr(self, name) for name in names})


@dataclass
class ExpertConfig:
    """Demonstration learning (Paper III-C): with probability ``p_demo`` an episode replays the
    expert's joint plan (``planner`` via ``cramp.solve``) and is trained by imitation.

    ``time_limit`` (seconds) and ``inflation`` go to the planner; an expert failure or time-out
    turns the episode into an ordinary RL episode and is counted, never retried.
    """

    planner: str = "odrmstar"
    p_demo: float = 0.5
    time_limit: float = 5.0
    inflation: float = 2.0

    def problems(self) -> list[str]:
        out = []
        if self.planner not in EXPERT_PLANNERS:
            out.append(f"planner must be one of {EXPERT_PLANNERS}, got {self.planner!r}")
        if not is_number(self.p_demo) or not 0.0 <= self.p_demo <= 1.0:
            out.append(f"p_demo must be a probability in [0, 1], got {self.p_demo!r}")
        if not is_number(self.time_limit) or self.time_limit <= 0:
            out.append(f"time_limit must be > 0 seconds, got {self.time_limit!r}")
        if not is_number(self.inflation) or self.inflation < 1.0:
            out.append(f"inflation must be >= 1, got {self.inflation!r}")
        return out


@dataclass
class CollectorConfig:
    """How experience is collected (Paper III-B: A2C / A3C workers; docs/training.md).

    ``kind``: ``sync`` (TorchRL ``MultiSyncCollector``, A2C), ``async`` (``MultiAsyncCollector``,
    the A3C flavour) or ``single`` (one in-process ``Collector``, for debugging and exact resume).
    Each batch holds ``num_workers * envs_per_worker * steps_per_batch`` env-steps (paper: T=256).
    ``timeout_s``: a worker that sends nothing for this long (or dies) ends the run with an error.
    ``reset_each_batch``: every batch starts fresh episodes (with the ``single`` collector the
    envs are also reseeded per batch from ``(seed, iteration)``): batches then coincide with
    episode starts, which makes an interrupted-and-resumed run bit-identical to an
    uninterrupted one (docs/training.md, "Resume").
    """

    kind: str = "sync"
    num_workers: int = 2
    envs_per_worker: int = 8
    steps_per_batch: int = 32
    timeout_s: float = 60.0
    reset_each_batch: bool = False
    # collector=ray / collector=distributed (docs/scaling.md). ``mode``: ``sync`` stacks
    # one batch from every worker (A2C), ``async`` takes whichever worker is ready (A3C flavour).
    mode: str = "sync"
    # Ray: null starts a private local instance (loopback, no dashboard unless ray_dashboard);
    # an address ("auto", "10.0.0.5:6379") joins an existing cluster. Resources per worker actor.
    ray_address: str | None = None
    ray_dashboard: bool = False
    worker_num_cpus: float = 1.0
    worker_num_gpus: float = 0.0
    worker_memory_gb: float = 1.0
    # torch.distributed: workers started as local processes (gloo on 127.0.0.1) or as SLURM jobs
    # through submitit; dist_port 0 picks a free port.
    dist_launcher: str = "local"
    dist_backend: str = "gloo"
    dist_port: int = 0
    slurm_partition: str = ""
    slurm_timeout_min: int = 60
    slurm_cpus_per_task: int = 4
    slurm_gpus_per_node: int = 0

    @property
    def frames_per_batch(self) -> int:
        workers = 1 if self.kind == "single" else self.num_workers
        return workers * self.envs_per_worker * self.steps_per_batch

    @property
    def one_worker_per_batch(self) -> bool:
        """Each batch comes from a single worker (``async``, or ray/distributed in async mode)."""
        return self.kind == "async" or (
            self.kind in ("ray", "distributed") and self.mode == "async"
        )

    def problems(self) -> list[str]:
        out = []
        if self.kind not in COLLECTOR_KINDS:
            out.append(f"kind must be one of {COLLECTOR_KINDS}, got {self.kind!r}")
        for name in ("num_workers", "envs_per_worker", "steps_per_batch"):
            value = getattr(self, name)
            if not is_int(value) or value < 1:
                out.append(f"{name} must be an integer >= 1, got {value!r}")
        if not is_number(self.timeout_s) or self.timeout_s <= 0:
            out.append(f"timeout_s must be > 0, got {self.timeout_s!r}")
        out.extend(self._scale_out_problems())
        return out

    def extra_problems(self, module_missing: Callable[[str], bool]) -> list[str]:
        """The optional packages this collector needs (pyproject's extras) that
        ``module_missing(name)`` says are not installed: a missing one is a config error
        naming the extra, not a traceback (checked without importing them; the caller,
        :func:`cramp.training.config.config_problems`, passes its finder)."""
        out = []
        if self.kind == "ray" and module_missing("ray"):
            out.append("kind=ray needs Ray, which is not installed: pip install 'cramp[ray]'")
        if self.kind == "distributed" and self.dist_launcher == "submitit" and module_missing(
            "submitit"
        ):
            out.append("dist_launcher=submitit needs submitit, which is not installed: "
                       "pip install 'cramp[slurm]'")
        return out

    def _scale_out_problems(self) -> list[str]:
        out = []
        if self.mode not in COLLECTION_MODES:
            out.append(f"mode must be one of {COLLECTION_MODES}, got {self.mode!r}")
        if self.ray_address is not None and not self.ray_address:
            out.append("ray_address must be null (start a local Ray) or a cluster address")
        for name in ("worker_num_cpus", "worker_num_gpus", "worker_memory_gb"):
            value = getattr(self, name)
            if not is_number(value) or value < 0:
                out.append(f"{name} must be a number >= 0, got {value!r}")
        if self.dist_launcher not in DIST_LAUNCHERS:
            out.append(f"dist_launcher must be one of {DIST_LAUNCHERS}, got {self.dist_launcher!r}")
        if self.dist_backend not in DIST_BACKENDS:
            out.append(f"dist_backend must be one of {DIST_BACKENDS}, got {self.dist_backend!r}")
        if not is_int(self.dist_port) or not 0 <= self.dist_port <= 65534:
            out.append(f"dist_port must be an integer in [0, 65534], got {self.dist_port!r}")
        for name in ("slurm_timeout_min", "slurm_cpus_per_task", "slurm_gpus_per_node"):
            value = getattr(self, name)
            if not is_int(value) or value < 0:
                out.append(f"{name} must be an integer >= 0, got {value!r}")
        return out


@dataclass
class OptimConfig:
    """Optimizer, learning-rate schedule and update shape (Paper III-B).

    ``num_minibatches`` splits each batch into that many groups of whole sequences (time is
    never shuffled: the LSTM needs it); ``epochs`` passes over the batch per iteration.
    ``lr_schedule`` decays from ``lr`` to ``lr * lr_end_factor`` over ``train.total_frames``.
    """

    name: str = "adam"
    lr: float = 1e-3
    weight_decay: float = 0.0
    lr_schedule: str = "constant"
    lr_end_factor: float = 0.1
    max_grad_norm: float = 10.0
    num_minibatches: int = 1
    epochs: int = 1

    def problems(self) -> list[str]:
        out = []
        if self.name not in OPTIMIZERS:
            out.append(f"name must be one of {OPTIMIZERS}, got {self.name!r}")
        if not is_number(self.lr) or self.lr <= 0:
            out.append(f"lr must be > 0, got {self.lr!r}")
        if not is_number(self.weight_decay) or self.weight_decay < 0:
            out.append(f"weight_decay must be >= 0, got {self.weight_decay!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            out.append(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not is_number(self.lr_end_factor) or not 0 <= self.lr_end_factor <= 1:
            out.append(f"lr_end_factor must be in [0, 1], got {self.lr_end_factor!r}")
        if not is_number(self.max_grad_norm) or self.max_grad_norm <= 0:
            out.append(f"max_grad_norm must be > 0, got {self.max_grad_norm!r}")
        for name in ("num_minibatches", "epochs"):
            value = getattr(self, name)
            if not is_int(value) or value < 1:
                out.append(f"{name} must be an integer >= 1, got {value!r}")
        return out


@dataclass
class LoggerConfig:
    """Where metrics go: tensorboard events and ``metrics.csv`` in the run dir, and a console line
    every ``console_every`` iterations (0 = silent)."""

    tensorboard: bool = True
    csv: bool = True
    console_every: int = 1
    exp_name: str = "cramp"

    def problems(self) -> list[str]:
        out = []
        if not is_int(self.console_every) or self.console_every < 0:
            out.append(f"console_every must be an integer >= 0, got {self.console_every!r}")
        if not self.exp_name:
            out.append("exp_name must not be empty")
        return out


@dataclass
class CheckpointConfig:
    """Checkpoints under ``<run dir>/<dir>/`` every ``every_iterations`` iterations or
    ``every_seconds`` of wall time, whichever comes first, keeping the last ``keep_last``.
    ``keep_best`` also keeps ``<dir>/best.pt``: the acting weights of the best held-out
    evaluation so far (higher ``eval/success_rate``, then lower ``eval/makespan_all``), so a
    later phase that lowers held-out success (A2C after imitation can) loses nothing."""

    dir: str = "checkpoints"
    every_iterations: int = 50
    every_seconds: float = 120.0
    keep_last: int = 3
    keep_best: bool = True

    def problems(self) -> list[str]:
        out = []
        if not self.dir:
            out.append("dir must not be empty")
        if not is_int(self.every_iterations) or self.every_iterations < 1:
            out.append(f"every_iterations must be an integer >= 1, got {self.every_iterations!r}")
        if not is_number(self.every_seconds) or self.every_seconds <= 0:
            out.append(f"every_seconds must be > 0, got {self.every_seconds!r}")
        if not is_int(self.keep_last) or self.keep_last < 1:
            out.append(f"keep_last must be an integer >= 1, got {self.keep_last!r}")
        if not isinstance(self.keep_best, bool):
            out.append(f"keep_best must be true or false, got {self.keep_best!r}")
        return out


@dataclass
class EvalConfig:
    """Periodic greedy evaluation on ``num_instances`` fixed held-out random instances drawn
    from ``seed`` (kept distinct from every training seed), each played once for at most
    ``max_steps`` steps (256: the paper's cap on 20x20). ``size``/``density``/``num_agents``
    null mean "as in ``env``". ``every_iterations`` 0 disables it. ``patience`` > 0 ends the RL
    phase (stop reason ``eval_patience``) after that many RL evaluations in a row without a new
    best (the best of every evaluation so far, imitation's included); 0 never stops early."""

    every_iterations: int = 25
    num_instances: int = 32
    max_steps: int = 256
    seed: int = 1_000_003
    size: int | None = None
    density: float | None = None
    num_agents: int | None = None
    patience: int = 0

    def problems(self) -> list[str]:
        out = []
        if not is_int(self.patience) or self.patience < 0:
            out.append(f"patience must be an integer >= 0, got {self.patience!r}")
        elif self.patience and self.every_iterations == 0:
            out.append("patience needs evaluations: every_iterations is 0")
        if not is_int(self.every_iterations) or self.every_iterations < 0:
            out.append(f"every_iterations must be an integer >= 0, got {self.every_iterations!r}")
        if not is_int(self.num_instances) or self.num_instances < 1:
            out.append(f"num_instances must be an integer >= 1, got {self.num_instances!r}")
        if not is_int(self.max_steps) or self.max_steps < 1:
            out.append(f"max_steps must be an integer >= 1, got {self.max_steps!r}")
        if not is_int(self.seed) or self.seed < 0:
            out.append(f"seed must be an integer >= 0, got {self.seed!r}")
        return out
