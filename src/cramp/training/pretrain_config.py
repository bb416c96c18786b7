"""Schema of the ``pretrain`` group: offline imitation before RL (Paper III-C) and its
instance-distribution mixture.

:class:`PretrainConfig` configures the phase of :mod:`cramp.training.pretrain_phase` (its
demonstration sets, behaviour cloning, DAgger rounds and hard-state relabelling);
:class:`MixtureComponent` is one entry of ``pretrain.mixture``. Its checks that need the
``env`` group (:meth:`PretrainConfig.mixture_problems`) are called by
:func:`cramp.training.config.config_problems`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from cramp.training.config_convert import is_finite, is_int, is_number
from cramp.training.config_groups import EXPERT_PLANNERS, TrainEnvConfig

__all__ = ["DAGGER_DECODES", "DAGGER_MASKS", "MIXTURE_REQUIRED", "MixtureComponent",
           "PretrainConfig"]

# The fields a pretraining mixture component must set (the rest default to the pretrain block).
MIXTURE_REQUIRED = ("size", "density", "num_agents")


DAGGER_DECODES = ("greedy", "sample")
"""``pretrain.dagger_decode``: the decodings of :class:`cramp.policy.Execution`."""
DAGGER_MASKS = ("valid", "walls", "none")
"""``pretrain.dagger_mask``: ``cramp.policy.MASKS``, repeated so the config is checked before
torch loads (held equal by a test)."""


@dataclass
class MixtureComponent:
    """One instance distribution of ``pretrain.mixture``: the ``env`` config with ``size``,
    ``density``, ``num_agents`` (required) and ``max_steps`` (null = ``env.max_steps``)
    replaced, demonstrated by ``planner`` (null = ``pretrain.planner``) in ``episodes``
    episodes (null = ``pretrain.episodes``)."""

    size: int | None = None
    density: float | None = None
    num_agents: int | None = None
    planner: str | None = None
    episodes: int | None = None
    max_steps: int | None = None

    def env_config(self, env: TrainEnvConfig) -> TrainEnvConfig:
        """``env`` with this component's distribution (and episode cap, when set)."""
        changes: dict[str, Any] = {"size": self.size, "density": self.density,
                                   "num_agents": self.num_agents}
        if self.max_steps is not None:
            changes["max_steps"] = self.max_steps
        return dataclasses.replace(env, **changes)

    def name(self, default_planner: str) -> str:
        """``20x20-d0.3-a8-odrmstar``: names the component's demonstration cache file."""
        planner = self.planner if self.planner is not None else default_planner
        return f"{self.size}x{self.size}-d{self.density:g}-a{self.num_agents}-{planner}"


@dataclass
class PretrainConfig:
    """Offline imitation pretraining before RL (paper III-C offline), run by
    :func:`cramp.training.pretrain_phase.run_pretraining`.

    ``episodes`` expert demonstrations (``planner``, ``time_limit`` per plan) on random
    instances of ``env`` are generated (or read from the ``.npz`` cache ``dataset``; null =
    ``<run dir>/demonstrations.npz``), replayed through the env and cloned for ``epochs``
    epochs, minibatches of ``batch_episodes`` whole episodes at learning rate ``lr``. Then up to
    ``dagger_rounds`` DAgger rounds: the greedy policy plays ``dagger_episodes`` fresh instances,
    the expert labels every state it reached (``dagger_time_limit`` per plan), and one epoch
    over all data follows. ``max_minutes`` bounds the phase (0 = no limit); ``only`` stops the
    run after it (checkpointed). RL then continues at ``finetune_lr`` (null = ``optim.lr``).
    ``episodes`` 0 disables the phase. A ``resume`` continues an unfinished phase where it
    stopped (:mod:`cramp.training.pretrain_resume`) and skips a finished one.

    ``ema_decay`` keeps an exponential moving average of the weights over the cloning updates
    (0 = off); the averaged weights play the DAgger rounds and the held-out evaluation and are
    the ones the phase leaves in the network. ``critic_coeff`` fits the value head to the
    demonstrations' discounted returns on a detached embedding (the trunk learns from imitation
    alone). ``critic_warmup_iterations`` RL iterations after the phase update the value head
    only, so the actor meets advantages from a critic fitted to its own returns.

    ``mixture`` (empty = ``env`` alone) trains on several instance distributions at once
    (:class:`MixtureComponent`): one cached demonstration set per component (files in the
    directory ``dataset``, null = the run dir), all replayed into one set of batches; DAgger
    round ``r`` plays component ``(dagger_first_component + r) mod K`` (a warm-started run
    can begin its rounds on the components an earlier run never reached). ``init_from`` (null,
    a checkpoint file or a run dir) loads the model weights before the phase on a fresh start
    (the model config must match). ``round_batches`` > 0 caps a DAgger round's epoch at that
    many batches: the round's new ones plus a seeded uniform sample of the older ones (0 =
    every batch so far).
    ``fallback_planner`` (null or an expert planner) labels the demonstrations and DAgger
    states that ``planner`` does not solve within its limit (LaCAM behind ODrM*: it answers
    dense and large teams in milliseconds); the logs count labels by source
    (``pretrain/labels_<planner>``, ``labels_on_goal``, ``labels_missing``). A DAgger round cut
    by ``max_minutes`` still trains one capped epoch on what it labelled.

    ``relabel_every`` > 0 adds hard-state relabelling to every DAgger round
    (:func:`cramp.training.pretrain_dagger.hard_state_demonstrations`): every that many steps the
    ``relabel_planner`` (``relabel_time_limit`` s) solves the state the policy reached, and each
    episode's worst window (more than ``relabel_threshold`` steps lost against the expert)
    becomes an expert episode from that state; such episodes are at most ``relabel_share`` of
    the batches.

    ``dagger_decode`` (``greedy`` | ``sample`` at ``dagger_temperature``), ``dagger_shield``
    (with ``dagger_swap``: PIBT's swap technique), ``dagger_mask`` (null: PRIMAL's valid-action
    mask as the model's ``greedy_valid_only`` says) and ``dagger_guidance`` choose how the policy
    acts in the DAgger rounds (:class:`cramp.policy.Execution`): the states labelled are the
    ones the policy reaches the way it is executed, so train for the shipped execution.
    """

    episodes: int = 3000
    epochs: int = 3
    dagger_rounds: int = 1000
    dagger_episodes: int = 64
    max_minutes: float = 13.0
    batch_episodes: int = 64
    lr: float = 2e-3
    finetune_lr: float | None = 3e-5
    planner: str = "odrmstar"
    time_limit: float = 5.0
    dagger_time_limit: float = 1.0
    dataset: str | None = None
    only: bool = False
    ema_decay: float = 0.995
    critic_coeff: float = 0.5
    critic_warmup_iterations: int = 50
    mixture: list[MixtureComponent] = field(default_factory=list)
    init_from: str | None = None
    round_batches: int = 32
    fallback_planner: str | None = None
    relabel_every: int = 0
    relabel_threshold: int = 3
    relabel_share: float = 0.25
    relabel_planner: str = "lacam"
    relabel_time_limit: float = 2.0
    dagger_decode: str = "greedy"
    dagger_temperature: float = 1.0
    dagger_shield: bool = False
    dagger_mask: str | None = None
    dagger_guidance: float = 0.0
    dagger_swap: bool = False
    dagger_first_component: int = 0

    def problems(self) -> list[str]:
        out = self._mixture_structure_problems()
        for name in ("episodes", "epochs", "dagger_rounds", "critic_warmup_iterations",
                     "round_batches", "dagger_first_component"):
            value = getattr(self, name)
            if not is_int(value) or value < 0:
                out.append(f"{name} must be an integer >= 0, got {value!r}")
        for name in ("dagger_episodes", "batch_episodes"):
            value = getattr(self, name)
            if not is_int(value) or value < 1:
                out.append(f"{name} must be an integer >= 1, got {value!r}")
        if not is_number(self.max_minutes) or self.max_minutes < 0:
            out.append(f"max_minutes must be >= 0 (0 = no limit), got {self.max_minutes!r}")
        for name in ("lr", "time_limit", "dagger_time_limit"):
            value = getattr(self, name)
            if not is_number(value) or value <= 0:
                out.append(f"{name} must be > 0, got {value!r}")
        if self.finetune_lr is not None and (
            not is_number(self.finetune_lr) or self.finetune_lr <= 0
        ):
            out.append(f"finetune_lr must be null or > 0, got {self.finetune_lr!r}")
        if self.planner not in EXPERT_PLANNERS:
            out.append(f"planner must be one of {EXPERT_PLANNERS}, got {self.planner!r}")
        if not is_number(self.ema_decay) or not 0 <= self.ema_decay < 1:
            out.append(f"ema_decay must be in [0, 1) (0 = off), got {self.ema_decay!r}")
        if not is_number(self.critic_coeff) or self.critic_coeff < 0:
            out.append(f"critic_coeff must be >= 0, got {self.critic_coeff!r}")
        if self.dataset is not None and not self.dataset:
            out.append("dataset must be null or a path")
        if self.only and self.episodes == 0:
            out.append("only=true needs episodes > 0 (there would be nothing to train)")
        if self.init_from is not None and not self.init_from:
            out.append("init_from must be null or a checkpoint file / run dir")
        for name in ("relabel_every", "relabel_threshold"):
            value = getattr(self, name)
            if not is_int(value) or value < 0:
                out.append(f"{name} must be an integer >= 0, got {value!r}")
        if not is_number(self.relabel_share) or not 0 < self.relabel_share <= 1:
            out.append(f"relabel_share must be in (0, 1], got {self.relabel_share!r}")
        if not is_number(self.relabel_time_limit) or self.relabel_time_limit <= 0:
            out.append(f"relabel_time_limit must be > 0, got {self.relabel_time_limit!r}")
        if self.relabel_planner not in EXPERT_PLANNERS:
            out.append(f"relabel_planner must be one of {EXPERT_PLANNERS}, "
                       f"got {self.relabel_planner!r}")
        if self.fallback_planner is not None and self.fallback_planner not in EXPERT_PLANNERS:
            out.append(f"fallback_planner must be null or one of {EXPERT_PLANNERS}, "
                       f"got {self.fallback_planner!r}")
        if self.dagger_decode not in DAGGER_DECODES:
            out.append(f"dagger_decode must be one of {list(DAGGER_DECODES)}, "
                       f"got {self.dagger_decode!r}")
        if not is_finite(self.dagger_temperature) or self.dagger_temperature <= 0:
            out.append(f"dagger_temperature must be a finite number > 0, "
                       f"got {self.dagger_temperature!r}")
        if not isinstance(self.dagger_shield, bool):
            out.append(f"dagger_shield must be true or false, got {self.dagger_shield!r}")
        if self.dagger_mask is not None and self.dagger_mask not in DAGGER_MASKS:
            out.append(f"dagger_mask must be null or one of {list(DAGGER_MASKS)}, "
                       f"got {self.dagger_mask!r}")
        if not is_finite(self.dagger_guidance) or self.dagger_guidance < 0:
            out.append(f"dagger_guidance must be a finite number >= 0, "
                       f"got {self.dagger_guidance!r}")
        if not isinstance(self.dagger_swap, bool):
            out.append(f"dagger_swap must be true or false, got {self.dagger_swap!r}")
        elif self.dagger_swap and self.dagger_shield is not True:
            out.append("dagger_swap=true needs dagger_shield=true (it is a shield option)")
        return out

    def _mixture_structure_problems(self) -> list[str]:
        """Missing fields, bad planner / episodes and repeated components (the env-dependent
        checks are :meth:`mixture_problems`)."""
        out: list[str] = []
        if not isinstance(self.mixture, list):
            return [f"mixture must be a list of components, got {self.mixture!r}"]
        seen: dict[tuple[Any, ...], int] = {}
        for i, comp in enumerate(self.mixture):
            where = f"mixture[{i}]"
            if not isinstance(comp, MixtureComponent):
                out.append(f"{where} must be a mapping with size, density, num_agents (and "
                           f"optionally planner, episodes, max_steps), got {comp!r}")
                continue
            missing = [name for name in MIXTURE_REQUIRED if getattr(comp, name) is None]
            out.extend(f"{where}.{name} is required" for name in missing)
            if comp.planner is not None and comp.planner not in EXPERT_PLANNERS:
                out.append(
                    f"{where}.planner must be null or one of {EXPERT_PLANNERS}, "
                    f"got {comp.planner!r}"
                )
            if comp.episodes is not None and (not is_int(comp.episodes) or comp.episodes < 1):
                out.append(f"{where}.episodes must be null or an integer >= 1, "
                           f"got {comp.episodes!r}")
            if missing:
                continue
            # Components share a cache directory, one file per name: a repeat would clash.
            key = (comp.size, comp.density, comp.num_agents, comp.planner or self.planner)
            if key in seen:
                out.append(f"{where} repeats mixture[{seen[key]}] (same size, density, "
                           "num_agents and planner: raise that component's episodes instead)")
            else:
                seen[key] = i
        return out

    def mixture_problems(self, env: TrainEnvConfig) -> list[str]:
        """Each component's env config checked like ``env`` (``pretrain.mixture[i].<field>``
        messages); problems ``env`` itself has are reported once, under ``env``."""
        if not isinstance(self.mixture, list):
            return []
        inherited = set(env.problems())
        out: list[str] = []
        for i, comp in enumerate(self.mixture):
            if not isinstance(comp, MixtureComponent) or any(
                getattr(comp, name) is None for name in MIXTURE_REQUIRED
            ):
                continue  # reported by problems()
            own = comp.env_config(env).problems()
            out.extend(f"pretrain.mixture[{i}].{p}" for p in own if p not in inherited)
        return out
