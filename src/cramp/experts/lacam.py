"""LaCAM, Lazy Constraints Addition search for MAPF (Okumura, AAAI 2023), with anytime refinement.

`plan` runs four phases inside one time limit:

1. **Tables.** Free-cell neighbours and one breadth-first goal-distance row per agent
   (`cramp.experts.lacam_graph`); the table build reads the clock and stops at the deadline.
2. **Guide paths.** Space utilisation optimisation (`cramp.experts.lacam_guide`, from
   "Engineering LaCAM*"): one path per agent, at most 10 steps longer than its shortest, that
   meets the other agents' paths as rarely as possible; PIBT prefers the guide's next cell.
3. **Search.** LaCAM (`cramp.experts.lacam_search`) over configurations, with PIBT with swap as
   its configuration generator (`cramp.experts.lacam_pibt`). A search that has not finished
   within its iteration budget restarts with a fresh seed, freshly drawn guide paths and twice
   the budget.
4. **Refinement.** The first plan found is improved by large neighbourhood search (MAPF-LNS,
   `cramp.experts.lacam_refine`): small groups of agents are replanned with space-time A*
   around the others and the new paths kept when the sum of costs does not grow. This is the
   "iterative refinement" of lacam3 (Okumura, "Engineering LaCAM*", AAMAS 2024). It stops at
   the deadline, once every agent arrives at its goal distance (an optimal plan), or after
   ``refine_patience`` iterations in a row without improvement.

Completeness: LaCAM's constraint tree of a node eventually lists every joint move, and there
are finitely many configurations, so a search that runs dry has expanded every reachable
configuration and "no_solution" is a proof. Restarts keep completeness because budgets grow
without bound. LaCAM is not optimal; the refinement lowers the sum of costs but proves nothing.

Conflict model: vertex and swap conflicts are forbidden, following and rotations are allowed
(POGEMA's ``soft`` rule; cramp's ``soft`` collision system executes the plans verbatim).
"""

from __future__ import annotations

import math
import numbers
import time
from typing import Any

import numpy as np

from cramp.experts.lacam_graph import distance_table, neighbor_table
from cramp.experts.lacam_guide import guide_paths
from cramp.experts.lacam_refine import refine as _refine
from cramp.experts.lacam_search import (
    FOUND,
    NO_SOLUTION,
    OUT_OF_BUDGET,
    OUT_OF_MEMORY,
    search,
)
from cramp.experts.pibt import seed_rng

__all__ = [
    "DEFAULT_NEIGHBORHOOD",
    "DEFAULT_REFINE_PATIENCE",
    "DEFAULT_RESTART_ITERATIONS",
    "check_options",
    "plan",
    "warmup",
]

DEFAULT_RESTART_ITERATIONS = 512
"""Iteration budget of `plan`'s first search (doubled on every restart)."""

DEFAULT_REFINE_PATIENCE = 256
"""Refinement iterations in a row without improvement after which `plan` stops refining."""

DEFAULT_NEIGHBORHOOD = 4
"""Agents replanned together in one refinement iteration."""

# Budget that means "no budget" (the largest the compiled counter compares against).
_NO_BUDGET = 2**62

# Memory the search's node table, the guide's visit table and the refinement's space-time
# tables may take (bytes); a phase that would need more is skipped (and says so in stats).
_SEARCH_MEMORY = 1 << 30
_GUIDE_MEMORY = 1 << 28
_REFINE_MEMORY = 1 << 29

# How much longer than its shortest path an agent's guide path may be (lacam3's default).
_GUIDE_MARGIN = 10

# Empty guide table (no guide paths).
_NO_GUIDE_KEYS = np.full(1, -1, dtype=np.int64)
_NO_GUIDE_NEXT = np.full(1, -1, dtype=np.int32)


def _as_int_points(value: Any, name: str, num_agents: int | None) -> np.ndarray:
    points = np.asarray(value)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"instance.{name} must have shape [A, 2] (row, col), got {points.shape}")
    if points.size and not np.issubdtype(points.dtype, np.integer):
        raise ValueError(f"instance.{name} must hold integers, got dtype {points.dtype}")
    if num_agents is not None and points.shape[0] != num_agents:
        raise ValueError(
            f"instance.{name} has {points.shape[0]} agents but instance.starts has {num_agents}"
        )
    return points.astype(np.int64)


def _check_cells(grid: np.ndarray, points: np.ndarray, name: str) -> None:
    height, width = grid.shape
    rows, cols = points[:, 0], points[:, 1]
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    blocked = np.ones(len(points), dtype=bool)
    blocked[inside] = grid[rows[inside], cols[inside]]
    bad = np.flatnonzero(~inside | blocked)
    if bad.size:
        agent = int(bad[0])
        row, col = int(rows[agent]), int(cols[agent])
        if not inside[agent]:
            raise ValueError(
                f"instance.{name}[{agent}] (row={row}, col={col}) is off the {height}x{width} map"
            )
        raise ValueError(f"instance.{name}[{agent}] (row={row}, col={col}) is an obstacle")
    flat = points[:, 0] * width + points[:, 1]
    unique, counts = np.unique(flat, return_counts=True)
    if np.any(counts > 1):
        cell = int(unique[np.argmax(counts > 1)])
        agents = np.flatnonzero(flat == cell).tolist()
        raise ValueError(
            f"instance.{name}: agents {agents} share cell (row={cell // width}, col={cell % width})"
        )


_warm = False


def warmup() -> float:
    """Compile LaCAM's numba kernels (or load them from numba's on-disk cache) now.

    `plan` calls it on its first use in a process, before its clock starts, so that one call
    takes longer than its ``time_limit`` (by seconds on a cold cache, a fraction of a second on
    a warm one; ``stats["warmup_s"]``). Calling it once up front, e.g. before timing anything,
    keeps every `plan` call within its limit. Returns the seconds it took (0 once warm).
    """
    global _warm
    if _warm:
        return 0.0
    began = time.perf_counter()
    # A 2x3 map where two agents must pass each other through the pocket: the search, every
    # refinement step and the table growth paths all run.
    grid = np.array([[False, False, False], [True, False, True]])
    neighbors, degree = neighbor_table(grid)
    starts = np.array([0, 2], dtype=np.int32)
    goals = np.array([2, 0], dtype=np.int32)
    distance, _ = distance_table(neighbors, degree, goals, math.inf)
    keys, values, _, _ = guide_paths(
        neighbors, degree, distance, starts, goals, 2, seed_rng(0), math.inf
    )
    _, configs, _ = search(
        neighbors, degree, distance, starts, goals, keys, values,
        seed_rng(0), math.inf, True, _NO_BUDGET, 1 << 20,
    )
    _refine(
        configs, starts, goals, neighbors, degree, distance, seed_rng(0), math.inf, 2, 4, 16
    )
    _warm = True
    return time.perf_counter() - began


def check_options(options: dict[str, Any]) -> None:
    """The registry's option check for ``planner="lacam"``: ``seed`` an integer (``ValueError``
    naming it)."""
    seed = options.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"argument 'seed' must be an integer, got {seed!r}")


def _check_arguments(time_limit: Any, restart_iterations: Any, refine_patience: Any,
                     neighborhood: Any) -> None:
    if (
        isinstance(time_limit, bool)
        or not isinstance(time_limit, numbers.Real)
        or not time_limit > 0  # type: ignore[operator]  # typeshed's Real has no __gt__
    ):
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
    for name, value in (
        ("restart_iterations", restart_iterations),
        ("refine_patience", refine_patience),
    ):
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1
        ):
            raise ValueError(f"{name} must be None or a positive integer, got {value!r}")
    if (
        isinstance(neighborhood, bool)
        or not isinstance(neighborhood, numbers.Integral)
        or neighborhood < 1
    ):
        raise ValueError(f"neighborhood must be a positive integer, got {neighborhood!r}")


def plan(
    instance: Any,
    *,
    time_limit: float,
    seed: int = 0,
    swap: bool = True,
    guide: bool = True,
    restart_iterations: int | None = DEFAULT_RESTART_ITERATIONS,
    refine: bool = True,
    refine_patience: int | None = DEFAULT_REFINE_PATIENCE,
    neighborhood: int = DEFAULT_NEIGHBORHOOD,
) -> tuple[np.ndarray | None, dict]:
    """Solve ``instance`` with LaCAM (Okumura, AAAI 2023) and refine the plan by LNS.

    ``instance`` needs ``grid`` (``bool[H, W]``, True = obstacle), ``starts`` and ``goals``
    (``int[A, 2]``, (row, col)). Returns ``(paths, stats)``: ``paths`` is ``int64[T+1, A, 2]``
    with ``paths[0]`` = starts and ``paths[-1]`` = goals, free of vertex and swap conflicts
    (following and rotations occur), or None when the time ran out before a plan was found or
    the search proved that none exists.

    ``time_limit`` (seconds, > 0) bounds the whole call, from checking the instance to
    returning: the clock starts once the numba kernels are compiled (see `warmup`) and every
    phase reads it at least every millisecond or so of work. ``swap`` enables PIBT's swap
    technique, ``guide`` the guide paths. ``restart_iterations`` (None: one search) is the
    iteration budget of the first search; an unfinished search restarts with a seed derived
    from ``(seed, run)``, new guide paths and twice the budget. ``refine`` (default True)
    improves the first plan found until the time limit, an optimal plan, or ``refine_patience``
    refinement iterations in a row without improvement (None: refine until the limit);
    ``neighborhood`` agents are replanned per iteration.

    ``stats``: ``iterations`` (constraint nodes expanded), ``high_level_nodes`` (distinct
    configurations), ``configurations`` (successful PIBT calls), ``low_level_nodes`` (all four
    summed over restarts), ``restarts``, ``runtime_s`` (from the clock's start to the return,
    every phase included), the phases' seconds ``tables_s``, ``guide_s``, ``search_s`` and
    ``refine_s``, ``lower_bound`` (the sum of the agents' goal distances), ``guide_passes`` and
    ``guide_collisions`` (of the first guide), with a plan ``initial_sum_of_costs`` (LaCAM's),
    ``sum_of_costs`` (the plan returned), ``refine_iterations`` and ``refine_improvements``;
    ``warmup_s`` when this call compiled the kernels, ``guide_skipped`` / ``refine_skipped``
    ("memory") when a phase would have needed too much memory, and on failure ``reason``
    ("timeout" or "no_solution"). The result is a function of ``seed`` alone when the search and
    the refinement end before the deadline (budgets count iterations, not seconds).
    """
    _check_arguments(time_limit, restart_iterations, refine_patience, neighborhood)
    compile_s = warmup()
    # The clock starts here: checking and converting the instance counts against the limit.
    began = time.perf_counter()
    deadline = began + float(time_limit)
    grid = np.asarray(instance.grid)
    if grid.ndim != 2 or grid.dtype != np.bool_:
        raise ValueError(
            f"instance.grid must be a bool [H, W] array, got {grid.dtype} of shape {grid.shape}"
        )
    starts = _as_int_points(instance.starts, "starts", None)
    goals = _as_int_points(instance.goals, "goals", starts.shape[0])
    _check_cells(grid, starts, "starts")
    _check_cells(grid, goals, "goals")
    num_agents = starts.shape[0]
    height, width = grid.shape
    stats: dict[str, Any] = {
        "iterations": 0,
        "high_level_nodes": 0,
        "configurations": 0,
        "low_level_nodes": 0,
        "restarts": 0,
    }
    if compile_s > 0:
        stats["warmup_s"] = compile_s

    def finish(paths: np.ndarray | None, reason: str | None = None):
        stats["runtime_s"] = time.perf_counter() - began
        if reason is not None:
            stats["reason"] = reason
        return paths, stats

    if num_agents == 0:
        stats["lower_bound"] = stats["initial_sum_of_costs"] = stats["sum_of_costs"] = 0
        return finish(np.zeros((1, 0, 2), dtype=np.int64))

    neighbors, degree = neighbor_table(np.ascontiguousarray(grid))
    start_flat = (starts[:, 0] * width + starts[:, 1]).astype(np.int32)
    goal_flat = (goals[:, 0] * width + goals[:, 1]).astype(np.int32)
    distance, complete = distance_table(neighbors, degree, goal_flat, deadline)
    stats["tables_s"] = time.perf_counter() - began
    if complete < num_agents:
        return finish(None, "timeout")
    start_distance = distance[np.arange(num_agents), start_flat]
    if np.any(start_distance >= neighbors.shape[0]):
        # An agent's goal lies in another connected component: no search needed.
        return finish(None, "no_solution")
    stats["lower_bound"] = int(start_distance.sum())

    guide_keys, guide_next = _NO_GUIDE_KEYS, _NO_GUIDE_NEXT
    layers = int(start_distance.max()) + _GUIDE_MARGIN + 1
    use_guide = guide and layers * (8 * neighbors.shape[0] + 8 * num_agents) <= _GUIDE_MEMORY
    if guide and not use_guide:
        stats["guide_skipped"] = "memory"
    stats["guide_s"] = 0.0
    guide_cost = 0.0
    search_began = time.perf_counter()
    max_nodes = max(1024, _SEARCH_MEMORY // (12 * num_agents + 40))
    budget = _NO_BUDGET if restart_iterations is None else int(restart_iterations)
    run = 0
    while True:
        # Run 0 uses the caller's seed itself; restarts derive theirs from (seed, run).
        run_seed = seed if run == 0 else _derived_seed(seed, run)
        left = deadline - time.perf_counter()
        # Fresh guide paths for every run, while they are cheap next to the time left (the
        # first run may spend half of it, as lacam3 does): which paths let PIBT through a
        # crowded map is largely luck, so restarts also redraw the guide.
        if use_guide and (run == 0 or guide_cost < left / 8):
            guide_began = time.perf_counter()
            guide_keys, guide_next, passes, collisions = guide_paths(
                neighbors, degree, distance, start_flat, goal_flat, _GUIDE_MARGIN,
                seed_rng(_derived_seed(seed, -2 - run)),
                guide_began + (left / 2 if run == 0 else left / 4),
            )
            guide_cost = time.perf_counter() - guide_began
            stats["guide_s"] += guide_cost
            if run == 0:
                stats["guide_passes"] = int(passes)
                stats["guide_collisions"] = int(collisions)
        outcome, configs, counters = search(
            neighbors, degree, distance, start_flat, goal_flat, guide_keys, guide_next,
            seed_rng(run_seed), deadline, bool(swap), budget, max_nodes,
        )
        stats["iterations"] += int(counters[0])
        stats["high_level_nodes"] += int(counters[1])
        stats["configurations"] += int(counters[2])
        stats["low_level_nodes"] += int(counters[3])
        if outcome not in (OUT_OF_BUDGET, OUT_OF_MEMORY):
            break
        if time.perf_counter() > deadline:
            break  # a restart would begin past the caller's limit
        run += 1
        budget = min(2 * budget, _NO_BUDGET)
    stats["restarts"] = run
    stats["search_s"] = time.perf_counter() - search_began - stats["guide_s"]
    if outcome != FOUND:
        return finish(None, "no_solution" if outcome == NO_SOLUTION else "timeout")

    initial = _sum_of_costs(configs, goal_flat)
    stats["initial_sum_of_costs"] = initial
    stats["refine_iterations"] = 0
    stats["refine_improvements"] = 0
    refine_began = time.perf_counter()
    horizon = configs.shape[0]
    space_time_bytes = neighbors.shape[0] * (2 * horizon + 40) * 20
    if refine and initial > stats["lower_bound"] and space_time_bytes <= _REFINE_MEMORY:
        configs, counters = _refine(
            configs, start_flat, goal_flat, neighbors, degree, distance,
            seed_rng(_derived_seed(seed, -1)), deadline, int(neighborhood),
            _NO_BUDGET if refine_patience is None else int(refine_patience), _NO_BUDGET,
        )
        stats["refine_iterations"] = int(counters[0])
        stats["refine_improvements"] = int(counters[1])
    elif refine and space_time_bytes > _REFINE_MEMORY:
        stats["refine_skipped"] = "memory"
    stats["refine_s"] = time.perf_counter() - refine_began
    stats["sum_of_costs"] = _sum_of_costs(configs, goal_flat)
    paths = np.empty((configs.shape[0], num_agents, 2), dtype=np.int64)
    paths[:, :, 0] = configs // width
    paths[:, :, 1] = configs % width
    return finish(paths)


def _derived_seed(seed: int, run: int) -> int:
    return int(
        np.random.SeedSequence([int(seed) & 0xFFFFFFFF, run & 0xFFFFFFFF]).generate_state(1)[0]
    )


def _sum_of_costs(configs: np.ndarray, goals: np.ndarray) -> int:
    """Sum of arrival times (`cramp.experts.solution`) of a plan of flat cells."""
    off_goal = configs != goals[None, :]
    # An agent's arrival is one past the last step it is off its goal (0 if never off it).
    last_off = off_goal.shape[0] - np.argmax(off_goal[::-1], axis=0)
    return int(np.where(off_goal.any(axis=0), last_off, 0).sum())
