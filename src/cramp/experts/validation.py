"""An independent checker for joint paths.

It shares no code with the planners: every rule is re-derived from the definitions of a valid
MAPF plan on a 4-connected grid (paths start at the starts, end on the goals, move at most one
cell per step, stay on free cells inside the map, and never put two agents on one cell or swap
two agents along one edge). Following (A enters the cell B leaves in the same step) and
rotations are allowed, as in the planners' cost model (the ``soft`` rule).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

VIOLATION_KINDS = ("shape", "start", "goal", "move", "bounds", "obstacle", "vertex", "swap")


@dataclass(frozen=True)
class Violation:
    """One broken rule: ``kind`` (one of `VIOLATION_KINDS`), the step and agents involved."""

    kind: str
    message: str
    t: int | None = None
    agents: tuple[int, ...] = ()

    def __str__(self) -> str:
        return self.message


@dataclass
class ValidationReport:
    """``ok`` is True when there is no violation; ``violations`` lists them in time order."""

    violations: list[Violation] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.violations

    @property
    def messages(self) -> list[str]:
        return [violation.message for violation in self.violations]

    def kinds(self) -> set[str]:
        return {violation.kind for violation in self.violations}

    def __bool__(self) -> bool:
        return self.ok

    def __str__(self) -> str:
        if self.ok:
            return "valid plan"
        return f"{len(self.violations)} violation(s):\n" + "\n".join(
            f"  - {message}" for message in self.messages
        )


class PlanValidationError(ValueError):
    """Raised by `validate` with ``raise_on_error=True``; ``report`` holds the details."""

    def __init__(self, report: ValidationReport):
        super().__init__(str(report))
        self.report = report


def _instance_arrays(instance: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        grid = np.asarray(instance.grid, dtype=bool)
        starts = np.asarray(instance.starts, dtype=np.int64)
        goals = np.asarray(instance.goals, dtype=np.int64)
    except AttributeError as exc:
        raise ValueError(
            f"validate: argument 'instance' needs grid, starts and goals ({exc})"
        ) from exc
    return grid, starts, goals


def validate(
    instance: Any,
    paths: Any,
    *,
    require_goals: bool = True,
    max_violations: int = 100,
    raise_on_error: bool = False,
) -> ValidationReport:
    """Check ``paths`` (``[T+1, A, 2]``, (row, col)) against ``instance``; return a report.

    Checked: the array shape, ``paths[0] == starts``, every agent on its goal at ``T``
    (skipped with ``require_goals=False``), moves of at most one 4-connected cell, cells inside
    the map and free of obstacles, vertex conflicts (two agents on one cell at ``t``) and swap
    conflicts (two agents exchanging cells between ``t`` and ``t+1``). Reporting stops after
    ``max_violations`` entries. With ``raise_on_error=True`` a non-empty report raises
    `PlanValidationError` (a ``ValueError``).
    """
    grid, starts, goals = _instance_arrays(instance)
    report = ValidationReport()
    found = report.violations

    def add(kind: str, message: str, t: int | None = None, agents: tuple[int, ...] = ()) -> bool:
        found.append(Violation(kind, message, t, agents))
        return len(found) >= max_violations

    arr = np.asarray(paths)
    num_agents = starts.shape[0]
    if arr.ndim != 3 or arr.shape[2] != 2 or arr.shape[0] < 1 or arr.shape[1] != num_agents:
        add("shape", f"paths must have shape [T+1, {num_agents}, 2], got {arr.shape}")
    elif not np.issubdtype(arr.dtype, np.integer):
        add("shape", f"paths must hold integers, got dtype {arr.dtype}")
    if found:
        return _finish(report, raise_on_error)
    arr = arr.astype(np.int64)
    height, width = grid.shape
    last = arr.shape[0] - 1

    for agent in range(num_agents):
        if not np.array_equal(arr[0, agent], starts[agent]):
            if add(
                "start",
                f"agent {agent}: path starts at {tuple(arr[0, agent])}, "
                f"start is {tuple(starts[agent])}",
                0,
                (agent,),
            ):
                return _finish(report, raise_on_error)

    for t in range(last + 1):
        cells = arr[t]
        for agent in range(num_agents):
            row, col = int(cells[agent, 0]), int(cells[agent, 1])
            if not (0 <= row < height and 0 <= col < width):
                if add(
                    "bounds",
                    f"t={t}: agent {agent} at ({row}, {col}) is off the {height}x{width} map",
                    t,
                    (agent,),
                ):
                    return _finish(report, raise_on_error)
            elif grid[row, col]:
                if add(
                    "obstacle",
                    f"t={t}: agent {agent} at ({row}, {col}) is on an obstacle",
                    t,
                    (agent,),
                ):
                    return _finish(report, raise_on_error)
        occupant: dict[tuple[int, int], int] = {}
        for agent in range(num_agents):
            cell = (int(cells[agent, 0]), int(cells[agent, 1]))
            other = occupant.setdefault(cell, agent)
            if other != agent:
                if add(
                    "vertex", f"t={t}: agents {other} and {agent} both at {cell}", t, (other, agent)
                ):
                    return _finish(report, raise_on_error)
        if t == last:
            break
        nxt = arr[t + 1]
        step = np.abs(nxt - cells).sum(axis=1)
        for agent in np.flatnonzero(step > 1).tolist():
            if add(
                "move",
                f"t={t}->{t + 1}: agent {agent} jumps from {tuple(cells[agent])} "
                f"to {tuple(nxt[agent])}",
                t,
                (int(agent),),
            ):
                return _finish(report, raise_on_error)
        start_of = {(int(cells[a, 0]), int(cells[a, 1])): a for a in range(num_agents)}
        for agent in range(num_agents):
            if step[agent] == 0:
                continue
            partner = start_of.get((int(nxt[agent, 0]), int(nxt[agent, 1])))
            if (
                partner is not None
                and partner > agent
                and np.array_equal(nxt[partner], cells[agent])
            ):
                if add(
                    "swap",
                    f"t={t}->{t + 1}: agents {agent} and {partner} swap "
                    f"{tuple(cells[agent])} <-> {tuple(cells[partner])}",
                    t,
                    (agent, partner),
                ):
                    return _finish(report, raise_on_error)

    if require_goals:
        for agent in range(num_agents):
            if not np.array_equal(arr[last, agent], goals[agent]):
                if add(
                    "goal",
                    f"t={last}: agent {agent} ends at {tuple(arr[last, agent])}, "
                    f"goal is {tuple(goals[agent])}",
                    last,
                    (agent,),
                ):
                    break
    return _finish(report, raise_on_error)


def _finish(report: ValidationReport, raise_on_error: bool) -> ValidationReport:
    if raise_on_error and not report.ok:
        raise PlanValidationError(report)
    return report
