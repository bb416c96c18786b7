"""Where each env's episodes come from: fixed instances, random instances, or a curriculum.

A sampler is asked for one instance per env reset, with that env's own random stream (see
`env_rng`), so env b's sequence of episodes depends only on (seed, b), not on the batch size or
on which other envs reset at the same time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from cramp.instances import Instance

__all__ = ["FixedInstances", "InstanceSampler", "RandomInstances", "env_rng"]


@runtime_checkable
class InstanceSampler(Protocol):
    """Source of episodes: ``sample(env_index, rng)`` returns the instance env ``env_index``
    plays next. ``num_agents`` is the agent count of every instance it returns."""

    num_agents: int

    def sample(self, env_index: int, rng: np.random.Generator) -> Instance: ...


def env_rng(seed: int, env_index: int) -> np.random.Generator:
    """The random stream of env ``env_index`` under ``seed``: independent of the batch size."""
    sequence = np.random.SeedSequence(int(seed), spawn_key=(int(env_index),))
    return np.random.Generator(np.random.PCG64(sequence))


class FixedInstances:
    """Env b always resets to ``instances[b]`` (evaluation on a benchmark set)."""

    def __init__(self, instances: Sequence[Instance]) -> None:
        self.instances = list(instances)
        if not self.instances:
            raise ValueError("FixedInstances needs at least one instance, got an empty sequence")
        counts = [int(inst.num_agents) for inst in self.instances]
        if len(set(counts)) != 1:
            first_bad = next(i for i, c in enumerate(counts) if c != counts[0])
            raise ValueError(
                "all instances must have the same number of agents: instances[0] has "
                f"{counts[0]}, instances[{first_bad}] has {counts[first_bad]}"
            )
        self.num_agents = counts[0]

    def __len__(self) -> int:
        return len(self.instances)

    def sample(self, env_index: int, rng: np.random.Generator) -> Instance:
        if not 0 <= env_index < len(self.instances):
            raise IndexError(
                f"env index {env_index} has no instance: FixedInstances holds "
                f"{len(self.instances)}"
            )
        return self.instances[env_index]


class RandomInstances:
    """Fresh random instance per episode (`cramp.instances.random_instance`)."""

    def __init__(self, size: int, density: float, num_agents: int) -> None:
        problems = []
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            problems.append(f"size must be an integer >= 1, got {size!r}")
        if not isinstance(density, (int, float, np.floating)) or not 0.0 <= density < 1.0:
            problems.append(f"density must be a number in [0, 1), got {density!r}")
        if (
            isinstance(num_agents, bool)
            or not isinstance(num_agents, (int, np.integer))
            or num_agents < 1
        ):
            problems.append(f"num_agents must be an integer >= 1, got {num_agents!r}")
        if problems:
            raise ValueError("invalid RandomInstances: " + "; ".join(problems))
        self.size = int(size)
        self.density = float(density)
        self.num_agents = int(num_agents)

    def sample(self, env_index: int, rng: np.random.Generator) -> Instance:
        from cramp.instances import random_instance

        return random_instance(self.size, self.density, self.num_agents, rng)
