"""Per-episode metrics and their aggregation over a set (Paper IV-B, "Evaluation metrics").

One `EpisodeRecord` per (planner, instance). The definitions, shared by centralised plans and
executed policies:

* **success**: every agent is on its goal at the same step, at or before the step cap.
* **makespan**: the number of steps until all agents are on their goals (the episode length of
  PRIMAL/PICO's tester); a failed episode counts the cap.
* **total moves**: non-stay actions summed over agents (Paper IV-B: "non-idle actions"). For an
  executed policy this includes moves that failed in a collision, as PICO's tester counts them;
  for a plan it is the number of position changes (plans contain no failed moves).
* **collisions**: failed moves by cause (agent, obstacle, out of bounds) and their total. The
  paper counts all three kinds (Paper IV-C), unlike PRIMAL/PICO (agent-agent only).
* **sum of costs**: the sum over agents of their arrival time (the step after which the agent
  stays on its goal, `cramp.experts.solution.arrival_times`); an agent not on its goal at the end
  of a failed episode counts the cap.

`aggregate` reports every metric twice, as PICO's tester does: averaged over the successful
episodes only (``*_success``, the figure the paper's Table I compares; see docs/evaluation.md)
and over all episodes with failures at the cap (``*_all``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from cramp.experts.solution import arrival_times

__all__ = [
    "AVERAGED_METRICS",
    "COLLISION_KINDS",
    "EpisodeRecord",
    "aggregate",
    "episode_metrics",
    "group_records",
    "make_record",
]

COLLISION_KINDS = ("agent", "obstacle", "bounds")
"""Order of the collision counters, as in the env's ``collisions`` [.., 3] (architecture.md)."""

AVERAGED_METRICS = (
    "makespan",
    "total_moves",
    "sum_of_costs",
    "collisions_agent",
    "collisions_obstacle",
    "collisions_bounds",
    "collisions_total",
    "agents_on_goal",
    "runtime_s",
)
"""Per-episode numbers that `aggregate` averages (over successes and over all episodes)."""


@dataclass
class EpisodeRecord:
    """The outcome of one planner on one instance; one JSONL line of the evaluation output.

    ``paths`` (``int[T+1, A, 2]``, the executed or planned positions) stays in memory for
    rendering and is left out of `to_json_dict`. ``note`` says why an episode failed when the
    reason is not the cap (planner time-out, invalid plan, ...).
    """

    suite: str
    set_name: str
    instance: int
    instance_id: str
    planner: str
    num_agents: int
    height: int
    width: int
    density: float
    max_steps: int
    collision_system: str
    success: bool
    makespan: int
    total_moves: int
    sum_of_costs: int
    collisions_agent: int
    collisions_obstacle: int
    collisions_bounds: int
    agents_on_goal: int
    runtime_s: float
    note: str = ""
    paths: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def collisions_total(self) -> int:
        return self.collisions_agent + self.collisions_obstacle + self.collisions_bounds

    def to_json_dict(self) -> dict[str, Any]:
        """Every field except ``paths``, plus ``collisions_total``; JSON-ready scalars."""
        data = asdict(self)
        data.pop("paths")
        data["collisions_total"] = self.collisions_total
        return data


def episode_metrics(
    positions: np.ndarray,
    goals: np.ndarray,
    max_steps: int,
    *,
    collisions: Sequence[int] | np.ndarray = (0, 0, 0),
    non_stay_actions: int | None = None,
) -> dict[str, Any]:
    """The metrics of one episode from its positions ``[T+1, A, 2]`` (``positions[0]`` = starts).

    ``T`` is the episode length: the step on which all agents stood on their goals, or the cap.
    A longer trajectory (a plan beyond the cap) is cut at ``max_steps``, and so fails unless it
    already finished. ``collisions`` holds the episode's (agent, obstacle, bounds) counts;
    ``non_stay_actions`` the executed non-stay actions (None: count position changes, for plans).
    Returns success, makespan, total_moves, sum_of_costs, collisions_* and agents_on_goal.
    """
    positions = np.asarray(positions, dtype=np.int64)
    goals = np.asarray(goals, dtype=np.int64)
    if positions.ndim != 3 or positions.shape[2] != 2 or positions.shape[1] != goals.shape[0]:
        raise ValueError(
            f"positions must be [T+1, A, 2] with A = {goals.shape[0]} agents, "
            f"got {positions.shape}"
        )
    if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    counts = np.asarray(collisions, dtype=np.int64).reshape(-1)
    if counts.shape != (3,) or np.any(counts < 0):
        raise ValueError(
            f"collisions must be 3 non-negative counts {COLLISION_KINDS}, got {collisions!r}"
        )
    positions = positions[: int(max_steps) + 1]
    on_goal_at_end = np.all(positions[-1] == goals, axis=1)
    success = bool(on_goal_at_end.all())
    arrival = arrival_times(positions, goals)
    if not success:
        # An unfinished agent costs the cap, whatever length the (cut) trajectory had.
        arrival = np.where(on_goal_at_end, arrival, int(max_steps))
    if non_stay_actions is None:
        moves = int(np.any(positions[1:] != positions[:-1], axis=2).sum())
    else:
        moves = int(non_stay_actions)
    return {
        "success": success,
        "makespan": int(arrival.max(initial=0)) if success else int(max_steps),
        "total_moves": moves,
        "sum_of_costs": int(arrival.sum()),
        "collisions_agent": int(counts[0]),
        "collisions_obstacle": int(counts[1]),
        "collisions_bounds": int(counts[2]),
        "agents_on_goal": int(on_goal_at_end.sum()),
    }


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def aggregate(records: Iterable[EpisodeRecord]) -> dict[str, Any]:
    """Summary of a set: ``episodes``, ``successes``, ``success_rate`` (percent) and, for every
    name in `AVERAGED_METRICS`, ``<name>_success`` (mean over successful episodes, NaN when there
    is none) and ``<name>_all`` (mean over all, failures at the cap)."""
    records = list(records)
    if not records:
        raise ValueError("aggregate needs at least one episode record, got none")
    ok = [r for r in records if r.success]
    out: dict[str, Any] = {
        "episodes": len(records),
        "successes": len(ok),
        "success_rate": 100.0 * len(ok) / len(records),
    }
    for name in AVERAGED_METRICS:
        out[f"{name}_success"] = _mean([float(getattr(r, name)) for r in ok])
        out[f"{name}_all"] = _mean([float(getattr(r, name)) for r in records])
    return out


def group_records(
    records: Iterable[EpisodeRecord],
) -> dict[tuple[str, str], list[EpisodeRecord]]:
    """Records keyed by ``(set_name, planner)``, in first-seen order."""
    groups: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for record in records:
        groups.setdefault((record.set_name, record.planner), []).append(record)
    return groups


def make_record(
    instance_set: Any, index: int, planner: str, result: dict[str, Any], note: str = ""
) -> EpisodeRecord:
    """An `EpisodeRecord` for instance ``index`` of ``instance_set`` (a
    `cramp.evaluation.protocol.InstanceSet`) from `episode_metrics` output plus ``runtime_s``
    (and optionally ``paths``, ``note``)."""
    instance = instance_set.instances[index]
    return EpisodeRecord(
        suite=instance_set.suite,
        set_name=instance_set.name,
        instance=index,
        instance_id=instance_set.ids[index],
        planner=planner,
        num_agents=instance.num_agents,
        height=instance.height,
        width=instance.width,
        density=instance_set.density,
        max_steps=instance_set.max_steps,
        collision_system=instance_set.collision_system,
        success=bool(result["success"]),
        makespan=int(result["makespan"]),
        total_moves=int(result["total_moves"]),
        sum_of_costs=int(result["sum_of_costs"]),
        collisions_agent=int(result["collisions_agent"]),
        collisions_obstacle=int(result["collisions_obstacle"]),
        collisions_bounds=int(result["collisions_bounds"]),
        agents_on_goal=int(result["agents_on_goal"]),
        runtime_s=float(result["runtime_s"]),
        note=note or str(result.get("note", "")),
        paths=result.get("paths"),
    )
