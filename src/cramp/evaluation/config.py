"""`EvaluationConfig`: what ``python -m cramp.evaluate`` runs (the keys of
``conf/evaluate/evaluate.yaml``). Imports nothing heavy, so a bad command line is refused
before torch loads."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["BASELINE_POLICIES", "CENTRALISED_PLANNERS", "PLANNERS", "EvaluationConfig"]

CENTRALISED_PLANNERS = ("lacam", "odrmstar")
BASELINE_POLICIES = ("stay", "random", "greedy")
PLANNERS = ("policy", *CENTRALISED_PLANNERS, *BASELINE_POLICIES)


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
    seed: int = 0
    progress: bool = True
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
        return out
