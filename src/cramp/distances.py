"""Breadth-first distance maps and connected components on 4-connected obstacle grids.

These are the shortest-path primitives everything else builds on: the goal reachability check
of an `Instance`, the distance-to-goal features, the blocking label (Paper III-E, PRIMAL's rule)
and the experts' heuristics. Grids are ``bool[H, W]`` with ``True`` = obstacle; moves are the four
cardinal steps, so a distance is the number of moves of a single agent on an empty map.
"""

from __future__ import annotations

import numba
import numpy as np

from cramp.contracts import MOVE_DELTA_TUPLES

__all__ = [
    "UNREACHABLE",
    "bfs_distance_map",
    "bfs_distance_maps",
    "connected_components",
]

UNREACHABLE = -1
"""Distance value of cells the source cannot reach, and of obstacle cells."""


# Row and column offsets of the four moves (up, down, left, right: actions 1..4).
_MOVE_ROW = np.array([d_row for d_row, _ in MOVE_DELTA_TUPLES], dtype=np.int64)
_MOVE_COL = np.array([d_col for _, d_col in MOVE_DELTA_TUPLES], dtype=np.int64)


@numba.njit(cache=True)
def _flood(
    obstacles: np.ndarray,
    source_row: int,
    source_col: int,
    out: np.ndarray,
    queue: np.ndarray,
    label: int,
) -> None:
    """Breadth-first flood from one free source cell over the cells of ``out`` that hold -1
    (not yet reached): each reached cell gets its BFS distance from the source (``label`` < 0)
    or the constant ``label`` (>= 0, component labelling).

    ``queue`` is scratch space of at least H*W flat indices, reused across calls so the batched
    callers allocate once.
    """
    height, width = obstacles.shape
    drow = _MOVE_ROW
    dcol = _MOVE_COL
    out[source_row, source_col] = 0 if label < 0 else label
    queue[0] = source_row * width + source_col
    head = 0
    tail = 1
    while head < tail:
        flat = queue[head]
        head += 1
        row = flat // width
        col = flat - row * width
        value = out[row, col] + 1 if label < 0 else label
        for k in range(4):
            r = row + drow[k]
            c = col + dcol[k]
            if r < 0 or r >= height or c < 0 or c >= width:
                continue
            if obstacles[r, c] or out[r, c] != -1:
                continue
            out[r, c] = value
            queue[tail] = r * width + c
            tail += 1


@numba.njit(cache=True)
def _bfs_into(
    obstacles: np.ndarray,
    source_row: int,
    source_col: int,
    out: np.ndarray,
    queue: np.ndarray,
) -> None:
    """Fill ``out`` (pre-set to UNREACHABLE) with BFS distances from one source cell."""
    _flood(obstacles, source_row, source_col, out, queue, -1)


@numba.njit(cache=True)
def _bfs_batch(obstacles: np.ndarray, sources: np.ndarray) -> np.ndarray:
    height, width = obstacles.shape
    count = sources.shape[0]
    out = np.full((count, height, width), -1, dtype=np.int32)
    queue = np.empty(height * width, dtype=np.int64)
    for k in range(count):
        _bfs_into(obstacles, sources[k, 0], sources[k, 1], out[k], queue)
    return out


@numba.njit(cache=True)
def _label_components(obstacles: np.ndarray) -> np.ndarray:
    height, width = obstacles.shape
    labels = np.full((height, width), -1, dtype=np.int32)
    queue = np.empty(height * width, dtype=np.int64)
    next_label = 0
    # Row-major scan: components are numbered in the order of their first (top-left-most) cell,
    # which makes the labelling deterministic and independent of anything but the grid.
    for start_row in range(height):
        for start_col in range(width):
            if obstacles[start_row, start_col] or labels[start_row, start_col] != -1:
                continue
            _flood(obstacles, start_row, start_col, labels, queue, next_label)
            next_label += 1
    return labels


def _as_grid(obstacles: np.ndarray) -> np.ndarray:
    grid = np.asarray(obstacles)
    if grid.ndim != 2:
        raise ValueError(f"obstacles must be a 2-D bool grid [H, W], got shape {grid.shape}")
    if grid.dtype != np.bool_:
        raise ValueError(f"obstacles must have dtype bool (True = obstacle), got {grid.dtype}")
    return np.ascontiguousarray(grid)


def _check_source(grid: np.ndarray, row: int, col: int, what: str) -> None:
    height, width = grid.shape
    if not (0 <= row < height and 0 <= col < width):
        raise ValueError(f"{what} (row={row}, col={col}) is off the {height}x{width} map")
    if grid[row, col]:
        raise ValueError(f"{what} (row={row}, col={col}) is an obstacle cell")


def bfs_distance_map(obstacles: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """Return the 4-connected move distance from ``source`` to every cell, ``int32[H, W]``.

    Obstacles and cells that cannot reach ``source`` hold ``UNREACHABLE``. Raises ``ValueError``
    if ``source`` (row, col) is off the map or on an obstacle.
    """
    grid = _as_grid(obstacles)
    row, col = (int(v) for v in source)
    _check_source(grid, row, col, "source")
    return _bfs_batch(grid, np.array([[row, col]], dtype=np.int64))[0]


def bfs_distance_maps(obstacles: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Batched `bfs_distance_map`: one map per row of ``sources`` (``int64[K, 2]``), ``[K, H, W]``.

    All K searches run in a single compiled call (the per-agent goal distance maps of an episode).
    """
    grid = _as_grid(obstacles)
    points = np.asarray(sources)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"sources must have shape [K, 2] (row, col), got {points.shape}")
    if points.size and not np.issubdtype(points.dtype, np.integer):
        raise ValueError(f"sources must hold integers, got dtype {points.dtype}")
    points = np.ascontiguousarray(points, dtype=np.int64)
    height, width = grid.shape
    inside = (
        (points[:, 0] >= 0) & (points[:, 0] < height) & (points[:, 1] >= 0) & (points[:, 1] < width)
    )
    bad = np.flatnonzero(~inside)
    if bad.size == 0:
        on_obstacle = grid[points[:, 0], points[:, 1]]
        bad = np.flatnonzero(on_obstacle)
    if bad.size:
        k = int(bad[0])
        _check_source(grid, int(points[k, 0]), int(points[k, 1]), f"sources[{k}]")
    return _bfs_batch(grid, points)


def connected_components(obstacles: np.ndarray) -> np.ndarray:
    """Label the 4-connected components of free cells, ``int32[H, W]``.

    Labels run 0..C-1 in row-major order of each component's first cell; obstacles are -1.
    """
    return _label_components(_as_grid(obstacles))
