"""The result of a centralised plan: joint paths plus the standard MAPF cost figures.

Cost definitions (used by every planner, the benchmarks and the docs, see ``docs/experts.md``):

* **arrival time** of agent ``i``: the smallest ``t`` such that the agent is on its goal at every
  step ``t, t+1, ..., T``. Waiting on the goal is therefore free *until the agent leaves it
  again*: an agent that reaches its goal at t=3, steps aside at t=6 and returns at t=8 has
  arrival time 8. An agent that is not on its goal at ``T`` (failed plan) counts ``T``.
* **sum_of_costs** (SoC): the sum of the arrival times over agents.
* **makespan**: the largest arrival time (0 when every agent starts on its goal).
* **total_moves**: the number of pairs ``(t, agent)`` with ``paths[t+1, agent] != paths[t, agent]``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def arrival_times(paths: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Per-agent arrival time (see the module docstring), ``int64[A]``."""
    paths = np.asarray(paths)
    goals = np.asarray(goals)
    num_steps = paths.shape[0] - 1
    on_goal = np.all(paths == goals[None, :, :], axis=2)  # [T+1, A]
    # Scan from the end: the agent is "settled" at t when it is on its goal at t..T.
    settled = np.flip(np.logical_and.accumulate(np.flip(on_goal, axis=0), axis=0), axis=0)
    arrival = np.full(paths.shape[1], num_steps, dtype=np.int64)
    for agent in np.flatnonzero(settled[-1]):
        arrival[agent] = int(np.argmax(settled[:, agent]))
    return arrival


def path_metrics(paths: np.ndarray, goals: np.ndarray) -> dict[str, int]:
    """``makespan``, ``sum_of_costs`` and ``total_moves`` of ``paths`` (``[T+1, A, 2]``)."""
    paths = np.asarray(paths)
    arrival = arrival_times(paths, goals)
    moved = np.any(paths[1:] != paths[:-1], axis=2)
    return {
        "makespan": int(arrival.max(initial=0)),
        "sum_of_costs": int(arrival.sum()),
        "total_moves": int(moved.sum()),
    }


@dataclass
class Solution:
    """A planner's answer for one instance.

    ``paths`` is ``int64[T+1, A, 2]`` (``(row, col)`` at t = 0..T, ``paths[0]`` = starts) or
    ``None`` when the planner found nothing (time-out, infeasible instance). ``success`` is
    True only when the paths exist, are conflict-free and every agent is on its goal at ``T``.
    The cost fields follow the module docstring and are ``None`` when ``paths`` is ``None``.
    ``info`` holds planner-specific counters (expansions, reason of failure, ...).
    """

    planner: str
    success: bool
    paths: np.ndarray | None
    runtime_s: float
    makespan: int | None = None
    sum_of_costs: int | None = None
    total_moves: int | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_paths(
        cls,
        planner: str,
        paths: np.ndarray | None,
        goals: np.ndarray,
        *,
        success: bool,
        runtime_s: float,
        info: dict[str, Any] | None = None,
    ) -> Solution:
        """Build a solution and fill the cost fields from ``paths`` and the agents' ``goals``."""
        metrics: dict[str, int | None] = {
            "makespan": None,
            "sum_of_costs": None,
            "total_moves": None,
        }
        if paths is not None:
            paths = np.asarray(paths, dtype=np.int64)
            metrics.update(path_metrics(paths, goals))
        return cls(
            planner=planner,
            success=bool(success),
            paths=paths,
            runtime_s=float(runtime_s),
            info=dict(info or {}),
            **metrics,
        )

    @property
    def num_steps(self) -> int | None:
        """``T`` (the number of timesteps in ``paths``), ``None`` without paths."""
        return None if self.paths is None else int(self.paths.shape[0] - 1)

    def to_json(self) -> str:
        """Serialise to a JSON string (paths as nested lists; ``info`` must be JSON-able)."""
        payload = {
            "planner": self.planner,
            "success": self.success,
            "paths": None if self.paths is None else self.paths.tolist(),
            "runtime_s": self.runtime_s,
            "makespan": self.makespan,
            "sum_of_costs": self.sum_of_costs,
            "total_moves": self.total_moves,
            "info": self.info,
        }
        return json.dumps(payload)

    @classmethod
    def from_json(cls, text: str) -> Solution:
        """Inverse of `to_json`; raises ``ValueError`` naming a missing or malformed field."""
        try:
            payload = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"Solution.from_json: not valid JSON ({exc})") from exc
        if not isinstance(payload, dict):
            raise ValueError("Solution.from_json: expected a JSON object")
        required = ("planner", "success", "paths", "runtime_s")
        missing = [key for key in required if key not in payload]
        if missing:
            raise ValueError(f"Solution.from_json: missing field(s) {missing}")
        paths = payload["paths"]
        if paths is not None:
            paths = np.asarray(paths, dtype=np.int64)
            if paths.ndim != 3 or paths.shape[2] != 2:
                raise ValueError(
                    f"Solution.from_json: field 'paths' must be [T+1, A, 2], got {paths.shape}"
                )
        return cls(
            planner=str(payload["planner"]),
            success=bool(payload["success"]),
            paths=paths,
            runtime_s=float(payload["runtime_s"]),
            makespan=payload.get("makespan"),
            sum_of_costs=payload.get("sum_of_costs"),
            total_moves=payload.get("total_moves"),
            info=dict(payload.get("info") or {}),
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Solution):
            return NotImplemented
        same_paths = (self.paths is None and other.paths is None) or (
            self.paths is not None
            and other.paths is not None
            and np.array_equal(self.paths, other.paths)
        )
        return same_paths and all(
            getattr(self, name) == getattr(other, name)
            for name in (
                "planner",
                "success",
                "runtime_s",
                "makespan",
                "sum_of_costs",
                "total_moves",
                "info",
            )
        )
