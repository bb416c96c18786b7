"""Typed training configuration: the whole run's :class:`TrainConfig`, assembled from the
groups' schemas and validated at once (Paper III-B, III-C, III-G; docs/training.md).

Hydra composes plain YAML from ``conf/``; :func:`build_config` then converts the composed tree
into these dataclasses and checks every value. All problems (wrong types, unknown keys, out of
range values, inconsistent combinations) are collected and raised together as one
:class:`ConfigError`, before any collector worker starts. Validation is done here rather than by
OmegaConf's structured configs because OmegaConf stops at the first bad value.

The schemas live beside what they configure: :mod:`cramp.training.config_groups` (``env``,
``expert``, ``collector``, ``optim``, ``logger``, ``checkpoint``, ``eval``),
:mod:`cramp.training.pretrain_config` (``pretrain`` and its mixture) and
:mod:`cramp.training.curriculum_config` (``curriculum``); the conversion of plain trees is
:mod:`cramp.training.config_convert`. The ``env`` and ``model`` groups reuse the env and model
packages' own dataclasses (:class:`cramp.envs.config.EnvConfig`,
:class:`cramp.models.config.ModelConfig`) so there is one definition of each field; ``loss``
reuses :class:`cramp.objectives.LossConfig`. This module re-exports every schema, so
``from cramp.training.config import ...`` reaches all of them. The values (defaults included)
live only in the YAML files, ``conf/<group>/<option>.yaml``; tests/test_config_yaml.py checks
every option's keys against these schemas and the default options' values against the
dataclass defaults.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from cramp.models.config import ModelConfig
from cramp.objectives.config import LossConfig
from cramp.training.config_convert import (
    flatten,
    is_int,
    is_number,
    to_dataclass,
    to_plain_dict,
)
from cramp.training.config_groups import (
    COLLECTION_MODES,
    COLLECTOR_KINDS,
    DIST_BACKENDS,
    DIST_LAUNCHERS,
    EXPERT_PLANNERS,
    LR_SCHEDULES,
    OPTIMIZERS,
    CheckpointConfig,
    CollectorConfig,
    EvalConfig,
    ExpertConfig,
    LoggerConfig,
    OptimConfig,
    TrainEnvConfig,
)
from cramp.training.curriculum_config import TrainCurriculumConfig, curriculum_problems
from cramp.training.pretrain_config import (
    DAGGER_DECODES,
    MIXTURE_REQUIRED,
    MixtureComponent,
    PretrainConfig,
)

__all__ = [
    "COLLECTION_MODES",
    "COLLECTOR_KINDS",
    "DAGGER_DECODES",
    "DIST_BACKENDS",
    "DIST_LAUNCHERS",
    "EXPERT_PLANNERS",
    "LR_SCHEDULES",
    "MIXTURE_REQUIRED",
    "OPTIMIZERS",
    "CheckpointConfig",
    "CollectorConfig",
    "ConfigError",
    "EvalConfig",
    "ExpertConfig",
    "LoggerConfig",
    "LossConfig",
    "MixtureComponent",
    "ModelConfig",
    "OptimConfig",
    "PretrainConfig",
    "TrainConfig",
    "TrainCurriculumConfig",
    "TrainEnvConfig",
    "build_config",
    "config_problems",
    "flatten",
    "loss_config_class",
    "register_schema_defaults",
    "to_plain_dict",
]

# The groups with their own range checks, in the order their problems are listed.
_GROUPS = ("env", "model", "loss", "expert", "collector", "optim", "logger", "checkpoint", "eval",
           "pretrain")


class ConfigError(ValueError):
    """Every problem of a training config, one per line, each naming its dotted key."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        listing = "\n  - ".join(self.problems)
        count = len(self.problems)
        super().__init__(f"invalid training config ({count} problem(s)):\n  - {listing}")


@dataclass
class TrainConfig:
    """The whole run. ``total_frames`` (env-steps; 0 = until interrupted) and ``max_minutes``
    (0 = no limit) stop it; ``resume`` continues from ``<run dir>/checkpoints/latest.pt``."""

    seed: int = 0
    device: str = "cpu"
    total_frames: int = 0
    max_minutes: float = 0.0
    resume: bool = False
    deterministic: bool = False
    env: TrainEnvConfig = field(default_factory=TrainEnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    # The ``curriculum`` group (Paper III-G; conf/curriculum/, docs/sweeps.md): the fields of
    # cramp.curriculum.CurriculumConfig plus ``per_batch_size``; null trains on env.size/density.
    curriculum: TrainCurriculumConfig | None = None


def register_schema_defaults() -> None:
    """Kept for callers of the old API; does nothing. The ``env``, ``model``, ``loss`` and
    ``pretrain`` defaults are YAML files now (``conf/<group>/default.yaml``), checked against
    these dataclasses by tests/test_config_yaml.py, so nothing is registered at start-up."""


def loss_config_class() -> type:
    """The loss package's config dataclass, the type of ``TrainConfig.loss`` (kept for callers
    from when that field was untyped)."""
    return LossConfig


def _module_missing(name: str) -> bool:
    """Whether the top-level module ``name`` cannot be imported (not installed)."""
    try:
        return importlib.util.find_spec(name) is None
    except (ImportError, ValueError):
        return True


def _group_problems(obj: Any, prefix: str) -> list[str]:
    """The object's own range checks (``problems()`` or ``validate()``), prefixed with its key."""
    if hasattr(obj, "problems"):
        return [p if p.startswith(prefix) else f"{prefix}.{p}" for p in obj.problems()]
    if hasattr(obj, "validate"):
        try:
            obj.validate()
        except ValueError as err:
            lines = [ln.strip(" -") for ln in str(err).splitlines()[1:] if ln.strip()]
            lines = lines or [str(err)]
            return [ln if ln.startswith(prefix) else f"{prefix}.{ln}" for ln in lines]
    return []


def config_problems(cfg: TrainConfig) -> list[str]:
    """Range and consistency problems of an already typed config (empty when valid)."""
    out: list[str] = []
    for name in _GROUPS:
        out.extend(_group_problems(getattr(cfg, name), name))
        if name == "collector":
            # The optional packages the collector needs, looked up by this module's finder.
            out.extend(f"collector.{p}" for p in cfg.collector.extra_problems(_module_missing))
    out.extend(cfg.pretrain.mixture_problems(cfg.env))
    if cfg.curriculum is not None:
        out.extend(curriculum_problems(cfg.curriculum, cfg.env.num_agents))
    if not is_int(cfg.seed) or cfg.seed < 0:
        out.append(f"seed must be an integer >= 0, got {cfg.seed!r}")
    if not is_int(cfg.total_frames) or cfg.total_frames < 0:
        out.append(f"total_frames must be an integer >= 0 (0 = no limit), got {cfg.total_frames!r}")
    if not is_number(cfg.max_minutes) or cfg.max_minutes < 0:
        out.append(f"max_minutes must be >= 0 (0 = no limit), got {cfg.max_minutes!r}")
    if cfg.device != "cpu":
        # The collectors share the CPU policy with the workers in place; a GPU learner would
        # need explicit weight sync, which this pipeline does not do yet.
        out.append(f"device must be 'cpu' (GPU training is not supported yet), got {cfg.device!r}")
    col = cfg.collector
    if is_int(col.num_workers) and is_int(col.envs_per_worker) and is_int(col.steps_per_batch):
        sequences = (1 if col.kind == "single" else col.num_workers) * col.envs_per_worker
        if col.one_worker_per_batch:
            sequences = col.envs_per_worker  # an async batch comes from one worker
        mb = cfg.optim.num_minibatches
        if is_int(mb) and mb > sequences:
            out.append(
                f"optim.num_minibatches ({mb}) exceeds the {sequences} sequences in one batch "
                "(minibatches are groups of whole sequences)"
            )
    out.extend(_observation_channel_problems(cfg))
    share = getattr(cfg.loss, "imitation_ranking", 0.0)
    if (is_number(share) and share > 0 and isinstance(cfg.env.heuristic_channels, bool)
            and not cfg.env.heuristic_channels):
        # The ranking target is read off the cost-to-go channels; without them the loss would
        # fail at its first batch, minutes into a run.
        out.append(f"loss.imitation_ranking={share!r} needs env.heuristic_channels=true "
                   "(the target ranks actions by the cost-to-go channels)")
    guidance = cfg.pretrain.dagger_guidance
    if (is_number(guidance) and guidance > 0 and isinstance(cfg.env.heuristic_channels, bool)
            and not cfg.env.heuristic_channels):
        out.append(f"pretrain.dagger_guidance={guidance!r} needs env.heuristic_channels=true "
                   "(guidance reads the agent's cost-to-go channels)")
    if cfg.optim.lr_schedule != "constant" and cfg.total_frames == 0:
        out.append(f"optim.lr_schedule={cfg.optim.lr_schedule!r} needs total_frames > 0")
    ev = cfg.eval
    if is_int(ev.seed) and is_int(cfg.seed) and ev.seed == cfg.seed:
        out.append(f"eval.seed ({ev.seed}) must differ from seed: held-out instances")
    for name in ("size", "num_agents"):
        value = getattr(ev, name)
        if value is not None and (not is_int(value) or value < 1):
            out.append(f"eval.{name} must be null or an integer >= 1, got {value!r}")
    if ev.density is not None and (not is_number(ev.density) or not 0 <= ev.density < 1):
        out.append(f"eval.density must be null or in [0, 1), got {ev.density!r}")
    return out


def _observation_channel_problems(cfg: TrainConfig) -> list[str]:
    """The network must read as many observation channels as the env writes: 4, or 8 with
    ``env.heuristic_channels``. Both keys are set by hand (nothing is derived), so a run never
    silently trains a different network than its config file says."""
    flag = cfg.env.heuristic_channels
    channels = cfg.model.observation_channels
    if not isinstance(flag, bool) or not is_int(channels):
        return []  # reported by the groups' own checks
    want = cfg.env.observation_channels
    if channels == want:
        return []
    return [
        f"model.observation_channels ({channels}) does not match env.heuristic_channels "
        f"({str(flag).lower()}): the env's observation has {want} channels, so set "
        f"model.observation_channels={want}"
        + ("" if flag else " or env.heuristic_channels=true")
    ]


def build_config(raw: Mapping[str, Any] | Any) -> TrainConfig:
    """Typed, validated :class:`TrainConfig` from a composed Hydra config (or plain mapping).

    Raises :class:`ConfigError` listing every problem at once.
    """
    if type(raw).__module__.startswith("omegaconf"):
        from omegaconf import OmegaConf

        raw = OmegaConf.to_container(raw, resolve=True)
    raw = {k: v for k, v in dict(raw).items() if k not in ("hydra", "experiment")}
    errors: list[str] = []
    cfg = to_dataclass(raw, TrainConfig, "", errors)
    if not errors:
        errors.extend(config_problems(cfg))
    else:
        # Range checks still run on whatever converted cleanly, so one pass reports everything.
        errors.extend(p for p in _safe_problems(cfg) if p not in errors)
    if errors:
        raise ConfigError(errors)
    return cfg


def _safe_problems(cfg: TrainConfig) -> list[str]:
    try:
        return config_problems(cfg)
    except (TypeError, AttributeError, ValueError):
        return []
