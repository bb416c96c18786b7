"""`EvaluationConfig`: what ``python -m cramp.evaluate`` runs (the keys of
``conf/evaluate/evaluate.yaml``). Imports nothing heavy, so a bad command line is refused
before torch loads."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "BASELINE_POLICIES",
    "CENTRALISED_PLANNERS",
    "DECODES",
    "MASKS",
    "PLANNERS",
    "SEARCH_PLANNERS",
    "SHIELDS",
    "STEPWISE_PLANNERS",
    "EvaluationConfig",
]

CENTRALISED_PLANNERS = ("lacam", "odrmstar")
STEPWISE_PLANNERS = ("pibt",)
"""No-learning planners that act step by step under the set's protocol (PIBT on BFS
preferences): run through ``cramp.solve`` like the centralised ones, with the set's collision
system and step cap."""
SEARCH_PLANNERS = (*CENTRALISED_PLANNERS, *STEPWISE_PLANNERS)
"""Planners run instance by instance through ``cramp.solve`` in worker processes."""
BASELINE_POLICIES = ("stay", "random", "greedy")
PLANNERS = ("policy", *SEARCH_PLANNERS, *BASELINE_POLICIES)
# The execution choices of planner=policy (cramp.policy.decoding; repeated here so a bad
# command line is refused before torch loads, and held equal to it by a test).
DECODES = ("greedy", "sample")
MASKS = ("valid", "walls", "none")
SHIELDS = ("none", "pibt")


@dataclass
class EvaluationConfig:
    """What `evaluate` runs; the fields of ``conf/evaluate/evaluate.yaml`` (docs/evaluation.md)."""

    suite: str = "table1"
    planners: Sequence[str] = ("policy",)
    # planner=policy: a checkpoint file or run folder; None is the policy shipped in the
    # package (cramp.pretrained.default_policy_path).
    checkpoint: str | None = None
    limit: int | None = None
    workers: int = 1
    time_limit: float = 10.0
    max_steps: int | None = None
    collision_system: str | None = None
    device: str = "cpu"
    render: int = 0
    # The random baseline's seed, planner=policy's sampling seed, planner=pibt's tie-breaks.
    seed: int = 0
    progress: bool = True
    # How planner=policy acts (cramp.policy.Execution; docs/evaluation.md).
    decode: str = "sample"
    temperature: float = 1.0
    mask: str = "valid"
    shield: str = "none"
    suite_options: dict[str, Any] = field(default_factory=dict)

    def problems(self) -> list[str]:
        """Every invalid field, one message each."""
        out = []
        unknown = [p for p in self.planners if p not in PLANNERS]
        if unknown:
            out.append(f"planner: unknown {unknown}; choose from {', '.join(PLANNERS)}")
        if not self.planners:
            out.append("planner: give at least one planner")
        if len(set(self.planners)) != len(self.planners):
            out.append(f"planner: {list(self.planners)} names a planner twice")
        if isinstance(self.checkpoint, str) and not self.checkpoint.strip():
            out.append("checkpoint is empty; give a file or run folder, or null for the "
                       "shipped policy")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            out.append(f"workers must be an integer >= 1, got {self.workers!r}")
        if not isinstance(self.time_limit, (int, float)) or not self.time_limit > 0:
            out.append(f"time_limit must be a positive number of seconds, got {self.time_limit!r}")
        if isinstance(self.render, bool) or not isinstance(self.render, int) or self.render < 0:
            out.append(f"render must be an integer >= 0, got {self.render!r}")
        return out + self.execution_problems()

    def execution_problems(self) -> list[str]:
        """The problems of the execution keys (decode, temperature, mask, shield, seed)."""
        out = []
        for name, allowed in (("decode", DECODES), ("mask", MASKS), ("shield", SHIELDS)):
            value = getattr(self, name)
            if value not in allowed:
                out.append(f"{name}: unknown value {value!r}; allowed: {', '.join(allowed)}")
        t = self.temperature
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t < float("inf"):
            out.append(f"temperature must be a finite number > 0, got {t!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            out.append(f"seed must be an integer, got {self.seed!r}")
        changed = [name for name, default in (("decode", "sample"), ("mask", "valid"),
                                              ("shield", "none"))
                   if getattr(self, name) != default]
        if changed and "policy" not in self.planners:
            out.append(
                f"{', '.join(changed)}: apply only to planner=policy, which is not among "
                f"the planners {list(self.planners)}"
            )
        return out

    def execution_options(self) -> dict[str, Any]:
        """The keyword arguments of `cramp.policy.Execution` for planner=policy."""
        return {"decode": self.decode, "temperature": self.temperature, "mask": self.mask,
                "shield": self.shield, "seed": self.seed}
