"""Expert demonstrations: a centralised plan turned into the env's joint actions (paper III-C).

CRAMP, like PRIMAL, imitates an expert: the expert plans the whole episode and the plan is
replayed in the env one joint action per step. A plan (``paths[t]``, conflict-free under the
planners' rule: no vertex or swap conflicts, followers and rotations allowed) does not always
replay verbatim, because the env's collision system decides what a joint action does:

- ``soft`` (simultaneous moves, followers and rotations succeed): every plan step is one env
  step, replayed verbatim.
- ``priority`` (agents act one at a time in index order into cells free at that moment): an
  agent following a leader with a *higher* index would bump into it, and a rotation cannot be
  executed at all. So each plan step is split into env sub-steps, as PRIMAL's ``parse_path``
  delays moves: in a sub-step, agents are visited in index order and an agent issues its move
  only if its target is free at its turn (the leader ahead of it moved already or the cell was
  empty); every other agent of the step waits ("stay") for the next sub-step. Every issued move
  therefore succeeds — a demonstration never contains a collision — and after the sub-steps of
  plan step ``t`` the agents stand exactly at ``paths[t]``. A plan step where no waiting agent
  can move (a rotation of three or more agents) cannot be replayed under ``priority``; the
  demonstration is then refused with ``reason="rotation"``.

Either way the replay reproduces the plan's configurations exactly and in order; under
``priority`` it may pass through extra intermediate configurations (``positions`` records them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cramp.contracts import ACTION_DELTAS, COLLISION_SYSTEMS
from cramp.experts.registry import solve
from cramp.experts.solution import Solution

__all__ = ["Demonstration", "DemonstrationError", "demonstration", "plan_to_actions"]


class DemonstrationError(ValueError):
    """A plan that cannot be replayed in the env (a jump of more than one cell, or a rotation
    under ``priority``)."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Demonstration:
    """An expert episode ready to replay.

    ``actions`` int64 ``[S, A]`` (0 stay, 1 up, 2 down, 3 left, 4 right), ``positions`` int64
    ``[S + 1, A, 2]`` where the env stands after each replayed step (``positions[0]`` = starts),
    ``plan_step`` int64 ``[S]`` the plan step each env step belongs to (``paths[plan_step[s]]``
    is reached at the end of that step's sub-steps). ``ok`` is False when the expert failed
    (time-out, no solution) or the plan cannot be replayed; ``reason`` then says why
    (``"timeout"``, ``"no_solution"``, ``"rotation"``, ...) and the arrays are empty.
    """

    solution: Solution
    collision_system: str
    actions: np.ndarray
    positions: np.ndarray
    plan_step: np.ndarray
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.reason is None

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])


# (drow, dcol) -> action index, the inverse of ACTION_DELTAS.
_DELTA_TO_ACTION = {(int(dr), int(dc)): a for a, (dr, dc) in enumerate(np.asarray(ACTION_DELTAS))}


def plan_to_actions(
    paths: np.ndarray, collision_system: str = "priority"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint actions whose replay under ``collision_system`` visits every ``paths[t]`` in order.

    Returns ``(actions [S, A], positions [S + 1, A, 2], plan_step [S])`` (module docstring for
    the rule). Raises `DemonstrationError` for a jump of more than one cell (``reason="jump"``)
    or, under ``priority``, a rotation (``reason="rotation"``).
    """
    if collision_system not in COLLISION_SYSTEMS:
        raise ValueError(
            f"argument 'collision_system' must be one of {list(COLLISION_SYSTEMS)}, "
            f"got {collision_system!r}"
        )
    paths = np.asarray(paths, dtype=np.int64)
    if paths.ndim != 3 or paths.shape[2] != 2 or paths.shape[0] < 1:
        raise ValueError(f"argument 'paths' must have shape [T+1, A, 2], got {paths.shape}")
    num_agents = paths.shape[1]
    actions: list[np.ndarray] = []
    positions: list[np.ndarray] = [paths[0].copy()]
    plan_step: list[int] = []
    current = paths[0].copy()
    for t in range(1, paths.shape[0]):
        target = paths[t]
        wanted = np.zeros(num_agents, dtype=np.int64)
        for i in np.flatnonzero(np.any(target != current, axis=1)):
            delta = (int(target[i, 0] - current[i, 0]), int(target[i, 1] - current[i, 1]))
            if delta not in _DELTA_TO_ACTION:
                raise DemonstrationError(
                    f"plan step {t}: agent {i} jumps from {tuple(current[i].tolist())} to "
                    f"{tuple(target[i].tolist())}",
                    reason="jump",
                )
            wanted[i] = _DELTA_TO_ACTION[delta]
        if collision_system == "soft":
            # Simultaneous moves: a conflict-free plan step is one env step.
            actions.append(wanted)
            current = target.copy()
            positions.append(current.copy())
            plan_step.append(t)
            continue
        pending = wanted != 0
        while pending.any():
            occupied = {(int(r), int(c)) for r, c in current}
            step = np.zeros(num_agents, dtype=np.int64)
            for i in np.flatnonzero(pending):  # index order: the order `priority` acts in
                cell = (int(target[i, 0]), int(target[i, 1]))
                if cell in occupied:
                    continue  # its leader has not left yet (or acts after it): wait
                occupied.discard((int(current[i, 0]), int(current[i, 1])))
                occupied.add(cell)
                step[i] = wanted[i]
                current[i] = target[i]
                pending[i] = False
            if not step.any():
                raise DemonstrationError(
                    f"plan step {t}: agents {np.flatnonzero(pending).tolist()} rotate; "
                    "a rotation cannot be executed under the 'priority' collision system",
                    reason="rotation",
                )
            actions.append(step)
            positions.append(current.copy())
            plan_step.append(t)
    if not actions:
        return (
            np.zeros((0, num_agents), dtype=np.int64),
            np.stack(positions),
            np.zeros(0, dtype=np.int64),
        )
    return np.stack(actions), np.stack(positions), np.asarray(plan_step, dtype=np.int64)


def demonstration(
    instance: Any,
    planner: str = "odrmstar",
    collision_system: str = "priority",
    *,
    time_limit: float = 5.0,
    **planner_options: Any,
) -> Demonstration:
    """Plan ``instance`` with ``planner`` (``cramp.solve``, :mod:`cramp.experts.registry`) and
    turn the plan into joint actions that replay it in the env under ``collision_system``
    (module docstring).

    An expert failure (time-out, no solution) or an unreplayable plan is a normal result:
    ``ok`` is False and ``reason`` says why. Bad arguments raise ``ValueError``.
    """
    if collision_system not in COLLISION_SYSTEMS:
        raise ValueError(
            f"argument 'collision_system' must be one of {list(COLLISION_SYSTEMS)}, "
            f"got {collision_system!r}"
        )
    solution = solve(instance, planner=planner, time_limit=time_limit, **planner_options)
    num_agents = int(np.asarray(instance.starts).shape[0])
    empty = (
        np.zeros((0, num_agents), dtype=np.int64),
        np.asarray(instance.starts, dtype=np.int64)[None].copy(),
        np.zeros(0, dtype=np.int64),
    )
    if not solution.success or solution.paths is None:
        reason = str(solution.info.get("reason") or solution.info.get("status") or "failed")
        return Demonstration(solution, collision_system, *empty, reason=reason)
    try:
        actions, positions, plan_step = plan_to_actions(solution.paths, collision_system)
    except DemonstrationError as error:
        return Demonstration(solution, collision_system, *empty, reason=error.reason)
    return Demonstration(solution, collision_system, actions, positions, plan_step)
