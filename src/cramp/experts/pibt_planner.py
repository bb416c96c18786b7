"""PIBT without learning, executed step by step in the env: the baseline CS-PIBT asks for.

Every step, each agent ranks its five actions by the BFS distance to its goal of the cell they
lead to (`cramp.experts.shield.bfs_preferences`, random tie-break), the CS-PIBT shield
(`cramp.experts.shield.PIBTShield`, one env) turns the ranking into a collision-free joint
action under the chosen collision system, and the env rule (`cramp.envs.rules.resolve_moves`)
executes it. This is PIBT (Okumura et al., AIJ 2022) run online, as Veerapaneni et al.
(ICAPS 2024) recommend showing next to any learnt policy with CS-PIBT: "PIBT with greedy
actions". It is incomplete (no search): agents can circle or block one another until
``max_steps``.
"""

from __future__ import annotations

import math
import numbers
import time
from typing import Any

import numpy as np

from cramp.contracts import COLLISION_SYSTEMS
from cramp.distances import connected_components
from cramp.envs.rules import (
    OUTCOME_COLLISION_AGENT,
    OUTCOME_COLLISION_BOUNDS,
    OUTCOME_COLLISION_OBSTACLE,
    collision_system_code,
    resolve_moves,
)
from cramp.experts.shield import PIBTShield, bfs_preferences

__all__ = ["check_options", "plan"]


def _check_collision_system(collision_system: Any) -> None:
    if collision_system not in COLLISION_SYSTEMS:
        raise ValueError(
            f"argument 'collision_system' must be 'priority' or 'soft', got {collision_system!r}"
        )


def _check_max_steps(max_steps: Any) -> None:
    if isinstance(max_steps, bool) or not isinstance(max_steps, numbers.Integral) or max_steps < 1:
        raise ValueError(f"argument 'max_steps' must be an integer >= 1, got {max_steps!r}")


def _check_seed(seed: Any) -> None:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"argument 'seed' must be an integer, got {seed!r}")


def _check_swap(swap: Any) -> None:
    if not isinstance(swap, (bool, np.bool_)):
        raise ValueError(f"argument 'swap' must be True or False, got {swap!r}")


def check_options(options: dict[str, Any]) -> None:
    """The registry's option check for ``planner="pibt"``: ``ValueError`` naming the argument
    (the same checks `plan` makes)."""
    _check_collision_system(options.get("collision_system", "priority"))
    _check_max_steps(options.get("max_steps", 256))
    _check_seed(options.get("seed", 0))
    _check_swap(options.get("swap", False))

_compiled = False


def _warm_up() -> None:
    """Compile (or load from numba's cache) the shield and the env rule on a two-cell map, so
    that the caller's time limit is spent planning."""
    global _compiled
    if _compiled:
        return
    obstacles = np.zeros((1, 1, 2), dtype=bool)
    sizes = np.ones(1, dtype=np.int64), np.full(1, 2, dtype=np.int64)
    positions = np.zeros((1, 1, 2), dtype=np.int64)
    goals = np.array([[[0, 1]]], dtype=np.int64)
    for system in COLLISION_SYSTEMS:
        shield = PIBTShield(obstacles, *sizes, system)
        shield.reset(positions, goals)
        shield.step(positions, goals, bfs_preferences(positions, goals, shield, 0))
    _compiled = True


def _points(instance: Any, name: str, grid: np.ndarray) -> np.ndarray:
    points = np.asarray(getattr(instance, name))
    if points.ndim != 2 or points.shape[1] != 2 or (
        points.size and not np.issubdtype(points.dtype, np.integer)
    ):
        raise ValueError(
            f"argument 'instance': {name} must be integers of shape [A, 2], got "
            f"{points.dtype} of shape {points.shape}"
        )
    points = points.astype(np.int64)
    height, width = grid.shape
    for agent, (row, col) in enumerate(points.tolist()):
        if not (0 <= row < height and 0 <= col < width) or grid[row, col]:
            raise ValueError(
                f"argument 'instance': {name}[{agent}] = ({row}, {col}) is off the map or on an "
                "obstacle"
            )
    if np.unique(points[:, 0] * width + points[:, 1]).size != points.shape[0]:
        raise ValueError(f"argument 'instance': two agents share a cell in {name}")
    return points


def plan(
    instance: Any,
    *,
    time_limit: float,
    collision_system: str = "priority",
    max_steps: int = 256,
    seed: int = 0,
    swap: bool = False,
) -> tuple[np.ndarray, dict]:
    """Run PIBT with BFS preferences on ``instance`` for at most ``max_steps`` env steps.

    ``instance`` needs ``grid`` (bool ``[H, W]``, True = obstacle), ``starts`` and ``goals``
    (int ``[A, 2]``, (row, col)). Each step the shield plans with `bfs_preferences` (ties drawn
    from ``numpy.random.default_rng(seed)``) and ``resolve_moves`` executes the actions under
    ``collision_system`` (``"priority"`` or ``"soft"``). Stops when every agent stands on its
    goal at the same step (``success``), after ``max_steps`` steps, or when ``time_limit``
    seconds (checked after every step; numba's one-off compilation happens before the clock
    starts) run out. ``swap`` turns on PIBT's swap technique (`PIBTShield` ``swap``; the
    registered ``planner="pibt_swap"`` is this with ``swap=True``).

    Returns ``(paths, info)``: ``paths`` int64 ``[T+1, A, 2]`` of the executed positions
    (``paths[0]`` = starts; always returned, also on failure) and ``info`` with ``success``,
    ``status`` (``"solved"``, ``"max_steps"``, ``"timeout"`` or ``"unreachable"`` when a goal
    lies in another component than its start: nothing is executed then), ``steps`` (T),
    ``moves`` (non-stay actions), ``collisions_agent``, ``collisions_obstacle``,
    ``collisions_bounds`` (all 0: the shield's actions never collide), ``collision_system``
    and ``runtime_s``. The paths are free of vertex and swap conflicts under either system
    (under ``soft`` they may contain rotations). Deterministic for a given ``seed``.

    Raises ``ValueError`` naming the argument: ``collision_system`` not ``"priority"`` /
    ``"soft"``, ``max_steps`` not an integer >= 1, ``time_limit`` not a positive number,
    ``seed`` not an integer, ``swap`` not a bool, a malformed ``instance``.
    """
    _check_collision_system(collision_system)
    _check_max_steps(max_steps)
    if (
        isinstance(time_limit, bool)
        or not isinstance(time_limit, numbers.Real)
        or math.isnan(time_limit)
        or time_limit <= 0
    ):
        raise ValueError(
            f"argument 'time_limit' must be a positive number of seconds, got {time_limit!r}"
        )
    _check_seed(seed)
    _check_swap(swap)
    missing = [name for name in ("grid", "starts", "goals") if not hasattr(instance, name)]
    if missing:
        raise ValueError(f"argument 'instance' lacks {', '.join(missing)}")
    grid = np.asarray(instance.grid)
    if grid.ndim != 2 or grid.dtype != np.bool_ or grid.size == 0:
        raise ValueError(
            f"argument 'instance': grid must be a non-empty bool [H, W] array, got {grid.dtype} "
            f"of shape {grid.shape}"
        )
    starts = _points(instance, "starts", grid)
    goals = _points(instance, "goals", grid)
    if goals.shape != starts.shape:
        raise ValueError(
            f"argument 'instance': {starts.shape[0]} starts but {goals.shape[0]} goals"
        )
    _warm_up()

    began = time.perf_counter()
    deadline = began + float(time_limit)
    system = collision_system_code(collision_system)
    info: dict[str, Any] = {
        "success": False,
        "status": "max_steps",
        "steps": 0,
        "moves": 0,
        "collisions_agent": 0,
        "collisions_obstacle": 0,
        "collisions_bounds": 0,
        "collision_system": collision_system,
    }
    labels = connected_components(grid)
    if np.any(labels[starts[:, 0], starts[:, 1]] != labels[goals[:, 0], goals[:, 1]]):
        info["status"] = "unreachable"
        info["runtime_s"] = time.perf_counter() - began
        return starts[None].copy(), info

    height, width = grid.shape
    obstacles = np.ascontiguousarray(grid)[None]
    heights = np.array([height], dtype=np.int64)
    widths = np.array([width], dtype=np.int64)
    shield = PIBTShield(obstacles, heights, widths, collision_system, seed=int(seed),
                        swap=bool(swap))
    positions = starts[None].copy()
    goals_b = goals[None]
    shield.reset(positions, goals_b)
    rng = np.random.default_rng(int(seed))
    trajectory = [starts]
    steps = 0
    solved = bool(np.array_equal(starts, goals))
    while not solved and steps < max_steps:
        if time.perf_counter() > deadline:
            info["status"] = "timeout"
            break
        preferences = bfs_preferences(positions, goals_b, shield, rng)
        actions = shield.step(positions, goals_b, preferences)
        positions, outcome = resolve_moves(positions, actions, obstacles, heights, widths, system)
        info["moves"] += int(np.count_nonzero(actions))
        info["collisions_agent"] += int(np.count_nonzero(outcome == OUTCOME_COLLISION_AGENT))
        info["collisions_obstacle"] += int(
            np.count_nonzero(outcome == OUTCOME_COLLISION_OBSTACLE)
        )
        info["collisions_bounds"] += int(np.count_nonzero(outcome == OUTCOME_COLLISION_BOUNDS))
        steps += 1
        trajectory.append(positions[0])
        solved = bool(np.array_equal(positions[0], goals))
    if solved:
        info["status"] = "solved"
    info["success"] = solved
    info["steps"] = steps
    info["runtime_s"] = time.perf_counter() - began
    return np.stack(trajectory).astype(np.int64, copy=False), info
