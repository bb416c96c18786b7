"""Grid tables shared by the ODrM* searches: flat cell ids, neighbours, distances, policies.

Paper III-C (the ODrM* expert): every agent's *individual optimal policy* is the steepest
descent on its BFS distance map to its goal (the cost-to-go of that agent alone). The tables are
built once per instance with numpy and stored as Python lists, because the searches index them
one cell at a time and list indexing is several times faster than numpy scalar indexing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cramp.contracts import ACTION_DELTA_TUPLES
from cramp.distances import UNREACHABLE, bfs_distance_maps


@dataclass(frozen=True)
class GridTables:
    """Per-instance lookup tables; cells are flat ids ``row * width + col``.

    ``neighbors[cell]``: reachable cells in one step, stay first, then actions 1-4.
    ``distance[agent][cell]``: BFS steps to the agent's goal (``UNREACHABLE`` = -1).
    ``policy[agent][cell]``: the next cell of the agent's individual optimal policy (the goal
    maps to itself; among equally short moves the lowest action id wins, for determinism).
    """

    height: int
    width: int
    neighbors: list[tuple[int, ...]]
    distance: list[list[int]]
    policy: list[list[int]]
    starts: tuple[int, ...]
    goals: tuple[int, ...]

    def to_cell(self, row: int, col: int) -> int:
        return row * self.width + col

    def to_rowcol(self, cells: np.ndarray) -> np.ndarray:
        """Flat ids ``int[...]`` to ``int64[..., 2]`` (row, col)."""
        cells = np.asarray(cells, dtype=np.int64)
        return np.stack([cells // self.width, cells % self.width], axis=-1)


def build_tables(grid: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> GridTables:
    """Build `GridTables` for ``grid`` (``bool[H, W]``, True = obstacle) and the agents."""
    grid = np.asarray(grid, dtype=bool)
    height, width = grid.shape
    free = ~grid
    cell_ids = np.arange(height * width, dtype=np.int64).reshape(height, width)

    # Neighbour cell of every cell per action, -1 where the move leaves the map or hits a wall.
    step_target = np.full((5, height, width), -1, dtype=np.int64)
    for action, (d_row, d_col) in enumerate(ACTION_DELTA_TUPLES):
        rows = np.arange(height)[:, None] + d_row
        cols = np.arange(width)[None, :] + d_col
        inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
        rows_c = np.clip(rows, 0, height - 1)
        cols_c = np.clip(cols, 0, width - 1)
        ok = inside & free[rows_c, cols_c] & free
        step_target[action] = np.where(ok, cell_ids[rows_c, cols_c], -1)
    flat_targets = step_target.reshape(5, -1).T  # [cells, 5]
    neighbors = [tuple(int(c) for c in row if c >= 0) for row in flat_targets]

    dist = bfs_distance_maps(grid, np.asarray(goals, dtype=np.int64)).reshape(len(goals), -1)
    dist = dist.astype(np.int64)
    # Steepest descent: the first action whose target is one step closer to the goal.
    target_dist = np.where(flat_targets[None] >= 0, dist[:, np.maximum(flat_targets, 0)], -2)
    wanted = (dist[:, :, None] - 1) == target_dist
    wanted[:, :, 0] = False
    best_action = np.argmax(wanted, axis=2)
    policy = np.take_along_axis(
        flat_targets[None].repeat(len(goals), 0), best_action[..., None], axis=2
    )[..., 0]
    at_goal_or_stuck = (dist <= 0) | ~wanted.any(axis=2)
    policy = np.where(at_goal_or_stuck, np.arange(height * width)[None, :], policy)

    return GridTables(
        height=height,
        width=width,
        neighbors=neighbors,
        distance=[row.tolist() for row in dist],
        policy=[row.tolist() for row in policy],
        starts=tuple(int(r) * width + int(c) for r, c in np.asarray(starts)),
        goals=tuple(int(r) * width + int(c) for r, c in np.asarray(goals)),
    )


def unreachable_agents(tables: GridTables) -> list[int]:
    """Agents whose goal cannot be reached from their start (the instance has no solution)."""
    return [
        agent
        for agent, start in enumerate(tables.starts)
        if tables.distance[agent][start] == UNREACHABLE
    ]
