"""The grid-world simulator and its TorchRL env (Paper III-A, III-B, III-E, III-F).

Names are imported lazily: the pure numpy/numba parts (``cramp.envs.rules``, ``simulator``, ...)
are used by the experts and must not pull torch in; only `make_env` / `CrampEnv` need it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cramp.lazy import lazy_exports

_LAZY = {
    "make_env": ("cramp.envs.torchrl_env", "make_env"),
    "CrampEnv": ("cramp.envs.torchrl_env", "CrampEnv"),
    "GridWorld": ("cramp.envs.simulator", "GridWorld"),
    "EnvConfig": ("cramp.envs.config", "EnvConfig"),
    "RewardConfig": ("cramp.envs.config", "RewardConfig"),
    "InstanceSampler": ("cramp.envs.samplers", "InstanceSampler"),
    "FixedInstances": ("cramp.envs.samplers", "FixedInstances"),
    "RandomInstances": ("cramp.envs.samplers", "RandomInstances"),
}

__all__ = [
    "CrampEnv",
    "EnvConfig",
    "FixedInstances",
    "GridWorld",
    "InstanceSampler",
    "RandomInstances",
    "RewardConfig",
    "make_env",
]

if TYPE_CHECKING:  # pragma: no cover
    from cramp.envs.config import EnvConfig, RewardConfig
    from cramp.envs.samplers import FixedInstances, InstanceSampler, RandomInstances
    from cramp.envs.simulator import GridWorld
    from cramp.envs.torchrl_env import CrampEnv, make_env


__getattr__, __dir__ = lazy_exports("cramp.envs", globals(), _LAZY)
