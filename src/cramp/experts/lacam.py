"""LaCAM, Lazy Constraints Addition search for MAPF (Okumura, AAAI 2023), with PIBT inside.

LaCAM searches the space of *configurations* (one cell per agent). A high-level node holds a
configuration, its parent, a PIBT priority per agent and a queue of *low-level constraint nodes*.
A constraint node fixes the next cells of the first ``depth`` agents in the node's priority
order; its children extend the constraint to one more agent in every possible way (stay or move
to a neighbour). Successors are produced lazily: each visit of a high-level node pops one
constraint node, adds its children to the queue and asks PIBT (`cramp.experts.pibt`) for a
successor configuration that respects it. The open list is a stack (depth-first), so the search
follows PIBT's greedy choice until a configuration repeats; the explored table (configuration ->
node) catches repeats and returns the search to the repeated node (Paper Algorithm 1, with the
open list of Sec. "LaCAM" and the PIBT generator of Sec. "Configuration Generator").

Completeness: the constraint tree of a node enumerates every successor configuration (the tree
of depth A lists every joint move), and configurations are finite, so when the open stack runs
dry every reachable configuration has been expanded: "no_solution" is then a proof. LaCAM is
*not* optimal: it returns the first goal configuration found, whose makespan and sum of costs are
typically well above the optimum on crowded maps.

Conflict model: vertex and swap conflicts are forbidden, following and rotations are allowed
(POGEMA's ``soft`` rule; cramp's ``soft`` collision system executes the plans verbatim).
"""

from __future__ import annotations

import math
import numbers
import time
from typing import Any

import numba
import numpy as np

from cramp.distances import UNREACHABLE, bfs_distance_maps
from cramp.experts.pibt import EMPTY, pibt_step, random_next, seed_rng

__all__ = ["DEFAULT_RESTART_ITERATIONS", "plan"]

# Search outcome codes of the compiled kernel.
_FOUND = 0
_NO_SOLUTION = 1
_TIMEOUT = 2
_OUT_OF_BUDGET = 3

# Counters returned by the kernel, by index.
_ITERATIONS = 0  # low-level constraint nodes popped (search iterations)
_HIGH_LEVEL_NODES = 1  # distinct configurations in the explored table
_CONFIGURATIONS = 2  # successful PIBT calls (new or repeated configurations)
_LOW_LEVEL_NODES = 3  # constraint nodes created
_NUM_COUNTERS = 4

DEFAULT_RESTART_ITERATIONS = 512
"""Iteration budget of `plan`'s first search (doubled on every restart)."""

# Budget that means "no budget" (the largest the compiled counter compares against).
_NO_BUDGET = 2**62

# How many search iterations run between two looks at the clock (each look leaves nopython mode).
_CLOCK_WORK = 1024
"""Agent-moves of search work between two clock reads (one iteration costs O(agents)), so the
deadline is checked every ``max(1, _CLOCK_WORK // agents)`` iterations: often enough for
thousands of agents, rarely enough to cost nothing for a few."""

_STEP_ROW = np.array([-1, 1, 0, 0], dtype=np.int64)
_STEP_COL = np.array([0, 0, -1, 1], dtype=np.int64)


def _neighbor_table(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free 4-neighbours of every cell as flat indices (``int32[V, 4]``, ``degree int32[V]``)."""
    height, width = grid.shape
    free = ~grid
    neighbors = np.full((height * width, 4), EMPTY, dtype=np.int32)
    degree = np.zeros(height * width, dtype=np.int32)
    rows, cols = np.nonzero(free)
    for k in range(4):
        r = rows + _STEP_ROW[k]
        c = cols + _STEP_COL[k]
        inside = (r >= 0) & (r < height) & (c >= 0) & (c < width)
        ok = inside.copy()
        ok[inside] = free[r[inside], c[inside]]
        src = (rows * width + cols)[ok]
        # Neighbours fill each row's slots from the left, in up, down, left, right order.
        neighbors[src, degree[src]] = (r[ok] * width + c[ok]).astype(np.int32)
        degree[src] += 1
    return neighbors, degree


@numba.njit(cache=True)
def _now() -> float:
    with numba.objmode(now="float64"):
        now = time.perf_counter()
    return now


@numba.njit(cache=True)
def _hash_config(config: np.ndarray) -> np.uint64:
    """64-bit hash of a configuration (multiply-xorshift over the cells)."""
    h = np.uint64(0xCBF29CE484222325)
    for k in range(config.shape[0]):
        h ^= np.uint64(config[k]) + np.uint64(0x9E3779B97F4A7C15) + (h << np.uint64(6))
        h *= np.uint64(0xFF51AFD7ED558CCD)
        h ^= h >> np.uint64(29)
    return h


@numba.njit(cache=True)
def _grow_2d(array: np.ndarray) -> np.ndarray:
    bigger = np.empty((array.shape[0] * 2, array.shape[1]), dtype=array.dtype)
    bigger[: array.shape[0]] = array
    return bigger


@numba.njit(cache=True)
def _grow_1d(array: np.ndarray) -> np.ndarray:
    bigger = np.empty(array.shape[0] * 2, dtype=array.dtype)
    bigger[: array.shape[0]] = array
    return bigger


@numba.njit(cache=True)
def _same(a: np.ndarray, b: np.ndarray) -> bool:
    for k in range(a.shape[0]):
        if a[k] != b[k]:
            return False
    return True


@numba.njit(cache=True)
def _table_find(
    table: np.ndarray, node_hash: np.ndarray, configs: np.ndarray, config: np.ndarray, h: np.uint64
) -> tuple[int, int]:
    """Open-addressing lookup: (node id or EMPTY, slot where it is or would be inserted)."""
    mask = table.shape[0] - 1
    slot = np.int64(h & np.uint64(mask))
    while True:
        node = table[slot]
        if node == EMPTY:
            return EMPTY, slot
        if node_hash[node] == h and _same(configs[node], config):
            return node, slot
        slot = (slot + 1) & mask


@numba.njit(cache=True)
def _rehash(table: np.ndarray, node_hash: np.ndarray, count: int) -> np.ndarray:
    bigger = np.full(table.shape[0] * 2, EMPTY, dtype=np.int32)
    mask = bigger.shape[0] - 1
    for node in range(count):
        slot = np.int64(node_hash[node] & np.uint64(mask))
        while bigger[slot] != EMPTY:
            slot = (slot + 1) & mask
        bigger[slot] = node
    return bigger


@numba.njit(cache=True)
def _search(
    neighbors: np.ndarray,
    degree: np.ndarray,
    distance: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    rng: np.ndarray,
    deadline: float,
    swap: bool,
    max_iterations: int,
) -> tuple[int, np.ndarray, np.ndarray]:
    """LaCAM's high-level search (Paper Algorithm 1). Returns (outcome, configs [T+1, A], counters).

    High-level nodes live in parallel arrays indexed by node id; the low-level constraint nodes
    of all of them share one pool, each high-level node owning a FIFO queue (linked through
    ``low_next``) of its pending constraint nodes, so the constraint tree is expanded breadth
    first as the paper prescribes.
    """
    num_agents = starts.shape[0]
    num_cells = neighbors.shape[0]
    counters = np.zeros(_NUM_COUNTERS, dtype=np.int64)

    # High-level nodes.
    capacity = 1024
    configs = np.empty((capacity, num_agents), dtype=np.int32)
    priorities = np.empty((capacity, num_agents), dtype=np.float64)
    orders = np.empty((capacity, num_agents), dtype=np.int32)
    parent = np.empty(capacity, dtype=np.int32)
    node_hash = np.empty(capacity, dtype=np.uint64)
    queue_head = np.empty(capacity, dtype=np.int32)
    queue_tail = np.empty(capacity, dtype=np.int32)
    table = np.full(4096, EMPTY, dtype=np.int32)
    # Low-level constraint nodes: constraint on agent orders[owner, depth - 1] to go to `where`.
    low_capacity = 8192
    low_parent = np.empty(low_capacity, dtype=np.int32)
    low_depth = np.empty(low_capacity, dtype=np.int32)
    low_where = np.empty(low_capacity, dtype=np.int32)
    low_next = np.empty(low_capacity, dtype=np.int32)
    low_count = 0
    # Open list: a stack of high-level node ids (repeats allowed, as in the paper).
    open_stack = np.empty(1024, dtype=np.int32)
    open_size = 0

    # PIBT scratch.
    current = np.empty(num_agents, dtype=np.int32)
    next_cells = np.empty(num_agents, dtype=np.int32)
    occupied_now = np.full(num_cells, EMPTY, dtype=np.int32)
    occupied_next = np.full(num_cells, EMPTY, dtype=np.int32)
    candidates = np.empty((num_agents, 5), dtype=np.int32)
    candidate_count = np.empty(num_agents, dtype=np.int32)
    candidate_next = np.empty(num_agents, dtype=np.int32)
    swap_partner = np.empty(num_agents, dtype=np.int32)
    keys = np.empty(5, dtype=np.float64)
    stack = np.empty(num_agents, dtype=np.int32)
    moves = np.empty(5, dtype=np.int32)

    # Root node: initial priorities are the normalised start-goal distance, a tie-break in
    # [0, 1) that favours agents with longer trips (PIBT paper, "epsilon_i").
    node_count = 1
    for i in range(num_agents):
        configs[0, i] = starts[i]
        priorities[0, i] = distance[i, starts[i]] / (num_cells + 1.0)
    orders[0] = np.argsort(-priorities[0], kind="mergesort").astype(np.int32)
    parent[0] = EMPTY
    node_hash[0] = _hash_config(configs[0])
    _, slot = _table_find(table, node_hash, configs, configs[0], node_hash[0])
    table[slot] = 0
    low_parent[0] = EMPTY
    low_depth[0] = 0
    low_where[0] = EMPTY
    low_next[0] = EMPTY
    low_count = 1
    queue_head[0] = 0
    queue_tail[0] = 0
    open_stack[0] = 0
    open_size = 1
    counters[_HIGH_LEVEL_NODES] = 1

    goal_node = EMPTY
    if np.array_equal(configs[0], goals):
        goal_node = 0
    outcome = _NO_SOLUTION
    if goal_node != EMPTY:
        outcome = _FOUND

    iterations = 0
    clock_every = max(1, _CLOCK_WORK // max(1, num_agents))
    while goal_node == EMPTY and open_size > 0:
        iterations += 1
        if iterations % clock_every == 0 and _now() > deadline:
            outcome = _TIMEOUT
            break
        if iterations > max_iterations:
            outcome = _OUT_OF_BUDGET
            break
        node = open_stack[open_size - 1]
        low = queue_head[node]
        if low == EMPTY:
            # Every successor of this configuration has been generated: it is finished.
            open_size -= 1
            continue
        queue_head[node] = low_next[low]
        if queue_head[node] == EMPTY:
            queue_tail[node] = EMPTY
        depth = low_depth[low]

        # Lazy expansion of the constraint tree: constrain the next agent in priority order to
        # each of its possible next cells, in random order.
        if depth < num_agents:
            agent = orders[node, depth]
            here = configs[node, agent]
            count = degree[here] + 1
            for k in range(count - 1):
                moves[k] = neighbors[here, k]
            moves[count - 1] = here
            for k in range(count - 1, 0, -1):
                j = int(random_next(rng) % np.uint64(k + 1))
                moves[k], moves[j] = moves[j], moves[k]
            if low_count + count > low_capacity:
                low_parent = _grow_1d(low_parent)
                low_depth = _grow_1d(low_depth)
                low_where = _grow_1d(low_where)
                low_next = _grow_1d(low_next)
                low_capacity = low_parent.shape[0]
            for k in range(count):
                child = low_count
                low_count += 1
                low_parent[child] = low
                low_depth[child] = depth + 1
                low_where[child] = moves[k]
                low_next[child] = EMPTY
                if queue_tail[node] == EMPTY:
                    queue_head[node] = child
                else:
                    low_next[queue_tail[node]] = child
                queue_tail[node] = child

        # Configuration generation: apply the constraints, then PIBT for everyone else.
        for i in range(num_agents):
            current[i] = configs[node, i]
            next_cells[i] = EMPTY
            occupied_now[current[i]] = i
        feasible = True
        walk = low
        while walk != EMPTY and low_depth[walk] > 0:
            agent = orders[node, low_depth[walk] - 1]
            cell = low_where[walk]
            walk = low_parent[walk]
            if occupied_next[cell] != EMPTY:
                feasible = False  # two constrained agents on one cell
                break
            occupant = occupied_now[cell]
            if occupant != EMPTY and occupant != agent and next_cells[occupant] == current[agent]:
                feasible = False  # two constrained agents swapping
                break
            next_cells[agent] = cell
            occupied_next[cell] = agent
        if feasible:
            feasible = pibt_step(
                orders[node],
                current,
                next_cells,
                occupied_now,
                occupied_next,
                neighbors,
                degree,
                goals,
                distance,
                candidates,
                candidate_count,
                candidate_next,
                swap_partner,
                keys,
                stack,
                rng,
                swap,
            )
        # Every reservation PIBT leaves behind is some agent's next cell (a reservation is only
        # overwritten together with its new holder's next cell), so this clears both tables.
        for i in range(num_agents):
            occupied_now[current[i]] = EMPTY
            if next_cells[i] != EMPTY:
                occupied_next[next_cells[i]] = EMPTY
        if not feasible:
            continue
        counters[_CONFIGURATIONS] += 1

        h = _hash_config(next_cells)
        known, slot = _table_find(table, node_hash, configs, next_cells, h)
        if known != EMPTY:
            # A repeat: resume the search from the known node (Paper Algorithm 1, line 16).
            successor = known
        else:
            if node_count == capacity:
                configs = _grow_2d(configs)
                priorities = _grow_2d(priorities)
                orders = _grow_2d(orders)
                parent = _grow_1d(parent)
                node_hash = _grow_1d(node_hash)
                queue_head = _grow_1d(queue_head)
                queue_tail = _grow_1d(queue_tail)
                capacity = configs.shape[0]
            successor = node_count
            node_count += 1
            configs[successor] = next_cells
            parent[successor] = node
            node_hash[successor] = h
            table[slot] = successor
            # Dynamic priorities (PIBT): +1 per step away from the goal, back to the tie-break
            # fraction once on it.
            for i in range(num_agents):
                previous = priorities[node, i]
                if next_cells[i] == goals[i]:
                    priorities[successor, i] = previous - math.floor(previous)
                else:
                    priorities[successor, i] = previous + 1.0
            orders[successor] = np.argsort(-priorities[successor], kind="mergesort").astype(
                np.int32
            )
            if low_count == low_capacity:
                low_parent = _grow_1d(low_parent)
                low_depth = _grow_1d(low_depth)
                low_where = _grow_1d(low_where)
                low_next = _grow_1d(low_next)
                low_capacity = low_parent.shape[0]
            root_low = low_count
            low_count += 1
            low_parent[root_low] = EMPTY
            low_depth[root_low] = 0
            low_where[root_low] = EMPTY
            low_next[root_low] = EMPTY
            queue_head[successor] = root_low
            queue_tail[successor] = root_low
            if 2 * node_count > table.shape[0]:
                table = _rehash(table, node_hash, node_count)
            if np.array_equal(next_cells, goals):
                goal_node = successor
                outcome = _FOUND
        if open_size == open_stack.shape[0]:
            open_stack = _grow_1d(open_stack)
        open_stack[open_size] = successor
        open_size += 1

    counters[_ITERATIONS] = iterations
    counters[_HIGH_LEVEL_NODES] = node_count
    counters[_LOW_LEVEL_NODES] = low_count
    if outcome != _FOUND:
        return outcome, np.empty((0, num_agents), dtype=np.int32), counters
    length = 0
    walk = goal_node
    while walk != EMPTY:
        length += 1
        walk = parent[walk]
    path = np.empty((length, num_agents), dtype=np.int32)
    walk = goal_node
    for t in range(length - 1, -1, -1):
        path[t] = configs[walk]
        walk = parent[walk]
    return outcome, path, counters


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
    for agent, (row, col) in enumerate(points.tolist()):
        if not (0 <= row < height and 0 <= col < width):
            raise ValueError(
                f"instance.{name}[{agent}] (row={row}, col={col}) is off the {height}x{width} map"
            )
        if grid[row, col]:
            raise ValueError(f"instance.{name}[{agent}] (row={row}, col={col}) is an obstacle")
    flat = points[:, 0] * width + points[:, 1]
    unique, counts = np.unique(flat, return_counts=True)
    if np.any(counts > 1):
        cell = int(unique[np.argmax(counts > 1)])
        agents = np.flatnonzero(flat == cell).tolist()
        raise ValueError(
            f"instance.{name}: agents {agents} share cell (row={cell // width}, col={cell % width})"
        )


_compiled = False


def _warm_up() -> None:
    """Compile (or load from numba's cache) the kernels on a two-cell map, so that the first
    real call's time limit is spent searching rather than compiling."""
    global _compiled
    if _compiled:
        return
    grid = np.zeros((1, 2), dtype=bool)
    neighbors, degree = _neighbor_table(grid)
    distance = np.array([[1, 0]], dtype=np.int32)
    _search(
        neighbors,
        degree,
        distance,
        np.array([0], dtype=np.int32),
        np.array([1], dtype=np.int32),
        seed_rng(0),
        math.inf,
        True,
        1,
    )
    _compiled = True


def plan(
    instance: Any,
    *,
    time_limit: float,
    seed: int = 0,
    swap: bool = True,
    restart_iterations: int | None = DEFAULT_RESTART_ITERATIONS,
) -> tuple[np.ndarray | None, dict]:
    """Solve ``instance`` with LaCAM (Okumura, AAAI 2023) using PIBT as configuration generator.

    ``instance`` needs ``grid`` (``bool[H, W]``, True = obstacle), ``starts`` and ``goals``
    (``int[A, 2]``, (row, col)). Returns ``(paths, stats)``: ``paths`` is ``int64[T+1, A, 2]``
    with ``paths[0]`` = starts and ``paths[-1]`` = goals, free of vertex and swap conflicts
    (following and rotations occur), or None when the search timed out or proved that no
    solution exists. ``stats`` holds ``iterations`` (constraint nodes expanded),
    ``high_level_nodes`` (distinct configurations), ``configurations`` (successful PIBT calls),
    ``low_level_nodes`` (summed over restarts), ``restarts``, ``runtime_s`` and, on failure,
    ``reason`` ("timeout" or "no_solution").

    The plan is complete (None with "no_solution" only after one search exhausted the whole
    reachable configuration space) but not optimal. ``swap`` enables PIBT's swap technique
    (`cramp.experts.pibt`). ``restart_iterations`` (None: a single search) is the iteration
    budget of the first search; an unfinished search restarts with a fresh seed and twice the
    budget, which cuts the heavy tail of solve times (docs/lacam.md) while keeping completeness,
    since budgets grow without bound. Deterministic for a given ``seed`` (budgets count
    iterations, not seconds); ``time_limit`` (seconds, > 0) bounds the whole call and is checked
    every few hundred iterations. Numba's one-off compilation happens before the clock starts.
    """
    if (
        isinstance(time_limit, bool)
        or not isinstance(time_limit, numbers.Real)
        or not time_limit > 0
    ):
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
    if restart_iterations is not None and (
        isinstance(restart_iterations, bool)
        or not isinstance(restart_iterations, numbers.Integral)
        or restart_iterations < 1
    ):
        raise ValueError(
            f"restart_iterations must be None or a positive integer, got {restart_iterations!r}"
        )
    grid = np.asarray(instance.grid)
    if grid.ndim != 2 or grid.dtype != np.bool_:
        raise ValueError(
            f"instance.grid must be a bool [H, W] array, got {grid.dtype} of shape {grid.shape}"
        )
    starts = _as_int_points(instance.starts, "starts", None)
    goals = _as_int_points(instance.goals, "goals", starts.shape[0])
    _check_cells(grid, starts, "starts")
    _check_cells(grid, goals, "goals")
    _warm_up()

    began = time.perf_counter()
    num_agents = starts.shape[0]
    height, width = grid.shape
    stats: dict[str, Any] = {
        "iterations": 0,
        "high_level_nodes": 0,
        "configurations": 0,
        "low_level_nodes": 0,
        "restarts": 0,
    }
    if num_agents == 0:
        stats["runtime_s"] = time.perf_counter() - began
        return np.zeros((1, 0, 2), dtype=np.int64), stats

    distance = bfs_distance_maps(np.ascontiguousarray(grid), goals).reshape(num_agents, -1)
    start_flat = (starts[:, 0] * width + starts[:, 1]).astype(np.int32)
    goal_flat = (goals[:, 0] * width + goals[:, 1]).astype(np.int32)
    if np.any(distance[np.arange(num_agents), start_flat] == UNREACHABLE):
        # An agent's goal lies in another connected component: no configuration search needed.
        stats["runtime_s"] = time.perf_counter() - began
        stats["reason"] = "no_solution"
        return None, stats
    neighbors, degree = _neighbor_table(np.ascontiguousarray(grid))
    deadline = began + float(time_limit)
    budget = _NO_BUDGET if restart_iterations is None else int(restart_iterations)
    run = 0
    while True:
        # Run 0 uses the caller's seed itself; restarts derive theirs from (seed, run).
        run_seed = (
            seed
            if run == 0
            else int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, run]).generate_state(1)[0])
        )
        outcome, configs, counters = _search(
            neighbors,
            degree,
            distance,
            start_flat,
            goal_flat,
            seed_rng(run_seed),
            deadline,
            bool(swap),
            budget,
        )
        stats["iterations"] += int(counters[_ITERATIONS])
        stats["high_level_nodes"] += int(counters[_HIGH_LEVEL_NODES])
        stats["configurations"] += int(counters[_CONFIGURATIONS])
        stats["low_level_nodes"] += int(counters[_LOW_LEVEL_NODES])
        if outcome != _OUT_OF_BUDGET:
            break
        if time.perf_counter() > deadline:
            # A restart would begin a fresh search past the caller's limit.
            outcome = _TIMEOUT
            break
        run += 1
        budget = min(2 * budget, _NO_BUDGET)
    stats["restarts"] = run
    stats["runtime_s"] = time.perf_counter() - began
    if outcome != _FOUND:
        stats["reason"] = "timeout" if outcome == _TIMEOUT else "no_solution"
        return None, stats
    paths = np.empty((configs.shape[0], num_agents, 2), dtype=np.int64)
    paths[:, :, 0] = configs // width
    paths[:, :, 1] = configs % width
    return paths, stats
