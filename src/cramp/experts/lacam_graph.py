"""Graph tables of the LaCAM planner: free-cell neighbours and per-agent goal distances.

Cells are flat indices ``row * width + col``. The distance table is filled one agent at a
time inside one compiled call that reads the clock between agents, so building it for
thousands of agents on a large map stops at the caller's deadline instead of overrunning it
(`cramp.experts.lacam`, docs/lacam.md "How closely time_limit is honoured").
"""

from __future__ import annotations

import time

import numba
import numpy as np

from cramp.contracts import ACTION_DELTAS
from cramp.experts.pibt import EMPTY

__all__ = ["distance_table", "neighbor_table", "now"]

# Row / column change of the four moves (actions 1..4: up, down, left, right).
_STEP_ROW = ACTION_DELTAS[1:, 0].copy()
_STEP_COL = ACTION_DELTAS[1:, 1].copy()

# Cell visits of breadth-first search between two clock reads.
_CLOCK_CELLS = 1 << 15


def neighbor_table(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free 4-neighbours of every cell as flat indices (``int32[V, 4]``, ``degree int32[V]``).

    Each row lists its neighbours from the left in up, down, left, right order; the unused
    slots (and every slot of an obstacle cell) hold EMPTY.
    """
    height, width = grid.shape
    free = ~np.asarray(grid, dtype=bool)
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
        neighbors[src, degree[src]] = (r[ok] * width + c[ok]).astype(np.int32)
        degree[src] += 1
    return neighbors, degree


@numba.njit(cache=True)
def now() -> float:
    """``time.perf_counter()`` from compiled code (leaves nopython mode for one call)."""
    with numba.objmode(value="float64"):
        value = time.perf_counter()
    return value


@numba.njit(cache=True)
def distance_table(
    neighbors: np.ndarray, degree: np.ndarray, goals: np.ndarray, deadline: float
) -> tuple[np.ndarray, int]:
    """Breadth-first goal distances, ``int32[A, V]``, and how many agents' rows are complete.

    Cells that cannot reach an agent's goal (and obstacles) hold ``V``, more than any distance,
    so a greedy choice never prefers them. Each row is initialised just before its search (the
    table's memory is first touched there, not in one block up front), and the clock is read
    after every ``_CLOCK_CELLS`` cells of work; past ``deadline`` the remaining rows are left
    unfilled and the count says so.
    """
    num_agents = goals.shape[0]
    num_cells = neighbors.shape[0]
    table = np.empty((num_agents, num_cells), dtype=np.int32)
    queue = np.empty(num_cells, dtype=np.int32)
    work = 0
    for agent in range(num_agents):
        row = table[agent]
        row[:] = num_cells
        row[goals[agent]] = 0
        queue[0] = goals[agent]
        head = 0
        tail = 1
        while head < tail:
            cell = queue[head]
            head += 1
            step = row[cell] + 1
            for k in range(degree[cell]):
                other = neighbors[cell, k]
                if row[other] > step:
                    row[other] = step
                    queue[tail] = other
                    tail += 1
        work += tail + num_cells // 8
        if work >= _CLOCK_CELLS:
            work = 0
            if now() > deadline:
                return table, agent + 1
    return table, num_agents
