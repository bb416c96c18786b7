"""cramp.distances against a plain-Python BFS reference on random grids."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cramp.distances import (
    UNREACHABLE,
    bfs_distance_map,
    bfs_distance_maps,
    connected_components,
)


def reference_bfs(grid: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    height, width = grid.shape
    dist = np.full((height, width), UNREACHABLE, dtype=np.int64)
    dist[source] = 0
    queue = deque([source])
    while queue:
        row, col = queue.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            r, c = row + dr, col + dc
            if 0 <= r < height and 0 <= c < width and not grid[r, c] and dist[r, c] < 0:
                dist[r, c] = dist[row, col] + 1
                queue.append((r, c))
    return dist


@st.composite
def grids(draw, max_side: int = 12):
    height = draw(st.integers(1, max_side))
    width = draw(st.integers(1, max_side))
    density = draw(st.floats(0.0, 0.6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    grid = rng.random((height, width)) < density
    free = np.argwhere(~grid)
    if free.size == 0:
        grid[0, 0] = False
        free = np.argwhere(~grid)
    return grid, free, rng


@given(grids())
def test_distance_map_matches_reference(case):
    grid, free, rng = case
    source = tuple(int(v) for v in free[rng.integers(len(free))])
    result = bfs_distance_map(grid, source)
    assert result.dtype == np.int32
    assert result.shape == grid.shape
    np.testing.assert_array_equal(result, reference_bfs(grid, source))


@given(grids())
def test_batched_maps_equal_single_maps(case):
    grid, free, rng = case
    count = int(rng.integers(0, min(len(free), 6) + 1))
    sources = free[rng.choice(len(free), size=count, replace=False)].astype(np.int64)
    batch = bfs_distance_maps(grid, sources)
    assert batch.dtype == np.int32
    assert batch.shape == (count, *grid.shape)
    for k in range(count):
        np.testing.assert_array_equal(batch[k], reference_bfs(grid, tuple(sources[k])))


@given(grids())
def test_components_agree_with_reachability(case):
    grid, free, rng = case
    labels = connected_components(grid)
    assert labels.dtype == np.int32
    assert (labels[grid] == -1).all()
    assert (labels[~grid] >= 0).all()
    assert set(np.unique(labels[~grid]).tolist()) == set(range(int(labels.max()) + 1))
    # Two free cells share a label iff one reaches the other.
    source = tuple(int(v) for v in free[rng.integers(len(free))])
    reachable = reference_bfs(grid, source) >= 0
    np.testing.assert_array_equal(labels == labels[source], reachable)


def test_hand_made_wall_and_pocket():
    grid = np.array(
        [
            [0, 0, 0, 0],
            [1, 1, 1, 0],
            [0, 1, 0, 0],
            [0, 1, 0, 0],
        ],
        dtype=bool,
    )
    expected = np.array(
        [
            [0, 1, 2, 3],
            [-1, -1, -1, 4],
            [-1, -1, 6, 5],
            [-1, -1, 7, 6],
        ]
    )
    np.testing.assert_array_equal(bfs_distance_map(grid, (0, 0)), expected)
    np.testing.assert_array_equal(
        connected_components(grid),
        [[0, 0, 0, 0], [-1, -1, -1, 0], [1, -1, 0, 0], [1, -1, 0, 0]],
    )


@pytest.mark.parametrize(
    ("source", "message"),
    [
        ((-1, 0), r"source \(row=-1, col=0\) is off the 2x3 map"),
        ((0, 3), r"source \(row=0, col=3\) is off the 2x3 map"),
        ((1, 1), r"source \(row=1, col=1\) is an obstacle cell"),
    ],
)
def test_bad_source_raises(source, message):
    grid = np.array([[0, 0, 0], [0, 1, 0]], dtype=bool)
    with pytest.raises(ValueError, match=message):
        bfs_distance_map(grid, source)


def test_bad_batched_source_names_its_index():
    grid = np.array([[0, 0, 0], [0, 1, 0]], dtype=bool)
    with pytest.raises(ValueError, match=r"sources\[1\] \(row=1, col=1\) is an obstacle cell"):
        bfs_distance_maps(grid, np.array([[0, 0], [1, 1]]))
    with pytest.raises(ValueError, match=r"sources\[0\] \(row=2, col=0\) is off the 2x3 map"):
        bfs_distance_maps(grid, np.array([[2, 0], [1, 1]]))
    with pytest.raises(ValueError, match=r"sources must have shape \[K, 2\]"):
        bfs_distance_maps(grid, np.array([0, 0]))


def test_bad_grid_raises():
    with pytest.raises(ValueError, match="dtype bool"):
        connected_components(np.zeros((3, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="2-D bool grid"):
        bfs_distance_map(np.zeros((3,), dtype=bool), (0, 0))
