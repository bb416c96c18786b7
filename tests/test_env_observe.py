"""Observation channels, goal vector, validity mask and neighbour graph (cramp.envs.observe)."""

from __future__ import annotations

import numpy as np
import pytest

from cramp.envs.observe import (
    CHANNEL_AGENTS,
    CHANNEL_GOAL,
    CHANNEL_NEIGHBOR_GOALS,
    CHANNEL_OBSTACLES,
    observe_agents,
    pad_world,
)

FOV = 10


def parse(text: str) -> np.ndarray:
    rows = [line.split() for line in text.strip().splitlines()]
    return np.array([[cell == "#" for cell in row] for row in rows], dtype=bool)


def observe_one_env(grid, positions, goals, prev_action=None, fov=FOV, max_neighbors=8):
    positions = np.asarray(positions, dtype=np.int64)[None]
    goals = np.asarray(goals, dtype=np.int64)[None]
    num_agents = positions.shape[1]
    if prev_action is None:
        prev_action = np.zeros((1, num_agents), dtype=np.int64)
    prev_action = np.asarray(prev_action, dtype=np.int64).reshape(1, num_agents)
    heights = np.array([grid.shape[0]])
    widths = np.array([grid.shape[1]])
    walls, occupancy = pad_world(grid[None], heights, widths, positions, fov)
    out = observe_agents(walls, occupancy, fov, positions, goals, prev_action, fov, max_neighbors)
    return {k: v[0] for k, v in out.items()}


def reference_observation(grid, positions, goals, i, fov=FOV):
    """Literal PRIMAL-style window reading, one agent at a time."""
    height, width = grid.shape
    half = fov // 2
    row, col = positions[i]
    top, left = row - half, col - half
    obs = np.zeros((4, fov, fov), dtype=np.uint8)
    for wr in range(fov):
        for wc in range(fov):
            r, c = top + wr, left + wc
            if not (0 <= r < height and 0 <= c < width) or grid[r, c]:
                obs[CHANNEL_OBSTACLES, wr, wc] = 1
    for j, (r, c) in enumerate(positions):
        if top <= r < top + fov and left <= c < left + fov:
            obs[CHANNEL_AGENTS, r - top, c - left] = 1
            if j != i:
                gr = min(max(goals[j][0] - top, 0), fov - 1)
                gc = min(max(goals[j][1] - left, 0), fov - 1)
                obs[CHANNEL_NEIGHBOR_GOALS, gr, gc] = 1
    gr, gc = goals[i][0] - top, goals[i][1] - left
    if 0 <= gr < fov and 0 <= gc < fov:
        obs[CHANNEL_GOAL, gr, gc] = 1
    return obs


def test_corner_agent_sees_off_map_as_obstacles_and_clamped_goals():
    # 12 x 16 map, one obstacle at (1, 2). Agent 0 at the top-left corner; agent 1 is visible at
    # (3, 4) with its goal far to the right and below (11, 15): clamped to the window's corner.
    # Agent 2 at (0, 9) is outside agent 0's window (cols -5..4), so its goal is not drawn.
    grid = np.zeros((12, 16), dtype=bool)
    grid[1, 2] = True
    positions = [(0, 0), (3, 4), (0, 9)]
    goals = [(2, 1), (11, 15), (4, 0)]
    out = observe_one_env(grid, positions, goals)
    obs = out["observation"][0]
    assert obs.dtype == np.uint8 and obs.shape == (4, FOV, FOV)
    # Window rows -5..4 and cols -5..4: the first five rows and columns are off the map.
    assert obs[CHANNEL_OBSTACLES, :5, :].all() and obs[CHANNEL_OBSTACLES, :, :5].all()
    assert obs[CHANNEL_OBSTACLES, 6, 7] == 1  # map cell (1, 2)
    assert obs[CHANNEL_OBSTACLES, 5:, 5:].sum() == 1
    # Agents channel: self at (5, 5), agent 1 at map (3, 4) -> window (8, 9); agent 2 invisible.
    assert obs[CHANNEL_AGENTS, 5, 5] == 1 and obs[CHANNEL_AGENTS, 8, 9] == 1
    assert obs[CHANNEL_AGENTS].sum() == 2
    # Own goal (2, 1) -> window (7, 6).
    assert obs[CHANNEL_GOAL].sum() == 1 and obs[CHANNEL_GOAL, 7, 6] == 1
    # Agent 1's goal (11, 15) -> window (16, 20), clamped to (9, 9); agent 2's goal not drawn.
    assert obs[CHANNEL_NEIGHBOR_GOALS].sum() == 1 and obs[CHANNEL_NEIGHBOR_GOALS, 9, 9] == 1


def test_own_goal_outside_window_is_not_drawn_and_goal_vector():
    grid = np.zeros((20, 20), dtype=bool)
    out = observe_one_env(grid, [(10, 10)], [(2, 16)])
    assert out["observation"][0, CHANNEL_GOAL].sum() == 0
    # dr = 2 - 10 = -8, dc = 16 - 10 = 6, mag = 10.
    np.testing.assert_allclose(out["goal_vector"][0], [-0.8, 0.6, 10.0], rtol=1e-6)
    assert out["goal_vector"].dtype == np.float32
    on_goal = observe_one_env(grid, [(3, 3)], [(3, 3)])
    assert (on_goal["goal_vector"] == 0).all()
    assert on_goal["observation"][0, CHANNEL_GOAL, 5, 5] == 1


def test_padding_of_a_smaller_map_behaves_as_off_map():
    # Env 0 is 3x3 padded inside a 6x6 buffer (env 1 is 6x6): padding cells are obstacles.
    small = np.zeros((3, 3), dtype=bool)
    big = np.zeros((6, 6), dtype=bool)
    obstacles = np.ones((2, 6, 6), dtype=bool)
    obstacles[0, :3, :3] = small
    obstacles[1] = big
    positions = np.array([[[2, 2]], [[2, 2]]], dtype=np.int64)
    goals = np.array([[[0, 0]], [[5, 5]]], dtype=np.int64)
    heights = np.array([3, 6])
    widths = np.array([3, 6])
    walls, occupancy = pad_world(obstacles, heights, widths, positions, FOV)
    out = observe_agents(
        walls, occupancy, FOV, positions, goals, np.zeros((2, 1), np.int64), FOV, 4
    )
    expected = reference_observation(small, [(2, 2)], [(0, 0)], 0)
    np.testing.assert_array_equal(out["observation"][0, 0], expected)
    # Moving down or right from (2, 2) in the 3x3 map leaves the map.
    assert out["action_mask"][0, 0].tolist() == [True, True, False, True, False]
    assert out["action_mask"][1, 0].tolist() == [True, True, True, True, True]


def test_matches_reference_on_random_states():
    rng = np.random.default_rng(3)
    for _ in range(30):
        height, width = rng.integers(3, 16, size=2)
        grid = rng.random((height, width)) < 0.25
        free = np.argwhere(~grid)
        if len(free) < 2:
            continue
        count = int(rng.integers(1, min(len(free), 20) + 1))
        positions = free[rng.choice(len(free), count, replace=False)]
        goals = free[rng.choice(len(free), count, replace=False)]
        out = observe_one_env(grid, positions, goals)
        for i in range(count):
            expected = reference_observation(grid, positions.tolist(), goals.tolist(), i)
            np.testing.assert_array_equal(out["observation"][i], expected)


def test_action_mask_rules():
    # . . . . .
    # . . # . .
    # . B A . .      A = agent 0 at (2, 2), B = agent 1 at (2, 1)
    # . . . . .
    grid = parse(
        """
        . . . . .
        . . # . .
        . . . . .
        . . . . .
        """
    )
    positions = [(2, 2), (2, 1)]
    goals = [(0, 0), (3, 4)]
    # No previous action: up blocked by the obstacle, left by agent 1; down and right free.
    out = observe_one_env(grid, positions, goals)
    assert out["action_mask"][0].tolist() == [True, False, True, False, True]
    # Previous action "left" (3): its reverse "right" (4) becomes invalid.
    out = observe_one_env(grid, positions, goals, prev_action=[3, 0])
    assert out["action_mask"][0].tolist() == [True, False, True, False, False]
    # Previous action "up" (1) forbids "down" (2); stay is always valid.
    out = observe_one_env(grid, positions, goals, prev_action=[1, 0])
    assert out["action_mask"][0].tolist() == [True, False, False, False, True]
    # Agent 1 at (2, 1): left (2, 0) free, right occupied by agent 0.
    assert out["action_mask"][1].tolist() == [True, True, True, True, False]
    # At the bottom-right corner the moves off the map are invalid.
    corner = observe_one_env(grid, [(3, 4)], [(0, 0)])
    assert corner["action_mask"][0].tolist() == [True, True, False, True, False]


def test_neighbours_nearest_first_ties_by_index_and_capped():
    grid = np.zeros((12, 12), dtype=bool)
    # Ego 0 at (6, 6). Agents 1 and 2 both at distance 1 (tie -> index order), 3 at sqrt(2),
    # 4 at distance 4, 5 outside the window (row 6 + 5 = 11 > 6 + 4).
    positions = [(6, 6), (6, 7), (5, 6), (7, 7), (6, 2), (11, 6)]
    goals = [(0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (0, 5)]
    out = observe_one_env(grid, positions, goals, max_neighbors=3)
    assert out["neighbor_index"][0].tolist() == [1, 2, 3]
    assert out["neighbor_offset"][0].tolist() == [[0, 1], [-1, 0], [1, 1]]
    np.testing.assert_allclose(out["neighbor_weight"][0], [1.0, 1.0, 1 / np.sqrt(2)], rtol=1e-6)
    assert out["neighbor_mask"][0].all()
    wide = observe_one_env(grid, positions, goals, max_neighbors=8)
    assert wide["neighbor_index"][0].tolist() == [1, 2, 3, 4, -1, -1, -1, -1]
    assert wide["neighbor_mask"][0].tolist() == [True] * 4 + [False] * 4
    assert wide["neighbor_weight"][0, 3] == pytest.approx(0.25)
    assert (wide["neighbor_weight"][0, 4:] == 0).all()
    # Agent 5 at (11, 6) sees agents within rows 6..15: agent 2 at (5, 6) is outside.
    assert 2 not in wide["neighbor_index"][5].tolist()


def test_table_paths_match_the_plain_scan():
    """The per-episode tables (obstacle windows, crowd free cells) give the same results as the
    plain scans, across a batch of differently sized maps."""
    from cramp.envs.crowd import crowd_density, window_free_cells
    from cramp.envs.observe import wall_windows

    rng = np.random.default_rng(8)
    sizes = [(5, 9), (12, 7), (3, 3), (10, 10)]
    num_agents = 6
    obstacles = np.ones((len(sizes), 12, 10), dtype=bool)
    positions = np.zeros((len(sizes), num_agents, 2), dtype=np.int64)
    goals = np.zeros_like(positions)
    for b, (h, w) in enumerate(sizes):
        grid = rng.random((h, w)) < 0.2
        grid.flat[: num_agents * 2] = False  # room for the agents
        obstacles[b] = True
        obstacles[b, :h, :w] = grid
        free = np.argwhere(~grid)
        positions[b] = free[rng.choice(len(free), num_agents, replace=False)]
        goals[b] = free[rng.choice(len(free), num_agents, replace=False)]
    heights = np.array([h for h, _ in sizes])
    widths = np.array([w for _, w in sizes])
    walls, occupancy = pad_world(obstacles, heights, widths, positions, FOV)
    prev = rng.integers(0, 5, size=(len(sizes), num_agents))
    plain = observe_agents(walls, occupancy, FOV, positions, goals, prev, FOV, 3)
    fast = observe_agents(
        walls, occupancy, FOV, positions, goals, prev, FOV, 3,
        windows=wall_windows(walls, FOV, FOV),
        crowd_free=window_free_cells(walls, FOV, 5), crowd_window=5,
    )
    for key, value in plain.items():
        np.testing.assert_array_equal(fast[key], value, err_msg=key)
    np.testing.assert_allclose(
        fast["crowd_density"], crowd_density(walls, occupancy, FOV, positions, 5)
    )
    for b, (h, w) in enumerate(sizes):
        grid = obstacles[b, :h, :w]
        for i in range(num_agents):
            expected = reference_observation(grid, positions[b].tolist(), goals[b].tolist(), i)
            np.testing.assert_array_equal(plain["observation"][b, i], expected)
