"""Blocking labels (PRIMAL's rule, the paper's threshold; cramp.envs.blocking)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cramp import Instance
from cramp.envs import make_env
from cramp.envs.blocking import blocking_labels, blocking_labels_reference
from cramp.envs.observe import pad_world


def labels(grid, positions, goals, fov=10, threshold=10, ego_mask=None):
    positions = np.asarray(positions, dtype=np.int64)[None]
    goals = np.asarray(goals, dtype=np.int64)[None]
    if ego_mask is None:
        ego_mask = np.ones(positions.shape[:2], dtype=bool)
    heights, widths = np.array([grid.shape[0]]), np.array([grid.shape[1]])
    _, occupancy = pad_world(grid[None], heights, widths, positions, fov)
    out = blocking_labels(grid[None], heights, widths, positions, goals, occupancy, fov, fov,
                          threshold, np.asarray(ego_mask, dtype=bool).reshape(1, -1))
    return out[0].tolist()


def ring(depth: int, length: int = 4) -> np.ndarray:
    """A ring corridor: the top row is the short way from (0, 0) to (0, length); the detour
    goes down column 0, along row ``depth`` and up column ``length`` (2 * depth steps longer).

        depth 2, length 4:   . . . . .
                             . # # # .
                             . . . . .
    """
    grid = np.zeros((depth + 1, length + 1), dtype=bool)
    grid[1:depth, 1:length] = True
    return grid


def test_dead_end_corridor_cut_off():
    # . . . E . . .   j = agent 1 at (0, 0) wants (0, 6); the ego (agent 0) at (0, 3) cuts it off.
    grid = np.zeros((1, 7), dtype=bool)
    assert labels(grid, [(0, 3), (0, 0)], [(0, 4), (0, 6)]) == [1.0, 0.0]
    # Agent 1 does not block agent 0: its cell is not on agent 0's path to (0, 4).


@pytest.mark.parametrize(("depth", "expected"), [(5, 1.0), (4, 0.0)])
def test_detour_threshold_is_inclusive(depth, expected):
    # Ego at (0, 2) on j's short way (0, 0) -> (0, 4): the detour is 2 * depth steps longer.
    grid = ring(depth)
    assert labels(grid, [(0, 2), (0, 0)], [(depth, 2), (0, 4)])[0] == expected
    # With threshold 8, depth 4 (8 steps longer) is blocking as well.
    assert labels(grid, [(0, 2), (0, 0)], [(depth, 2), (0, 4)], threshold=8)[0] == 1.0


def test_other_visible_agents_are_obstacles():
    # Depth-4 ring: alone the ego only forces an 8-step detour (not blocking). Agent 2 at (4, 2)
    # sits on the detour inside the ego's window, so with the ego the way is cut off.
    grid = ring(4)
    assert labels(grid, [(0, 2), (0, 0)], [(4, 3), (0, 4)])[0] == 0.0
    assert labels(grid, [(0, 2), (0, 0), (4, 2)], [(4, 3), (0, 4), (4, 1)])[0] == 1.0
    # The same agent outside a small window (fov 4: rows -2..1) is not an obstacle.
    assert labels(grid, [(0, 2), (0, 0), (4, 2)], [(4, 3), (0, 4), (4, 1)], fov=4)[0] == 0.0


def test_unreachable_goal_is_not_blocking():
    # Agent 2 stands on j's goal (0, 6): j's goal is unreachable even without the ego.
    grid = np.zeros((1, 7), dtype=bool)
    assert labels(grid, [(0, 3), (0, 0), (0, 6)], [(0, 4), (0, 6), (0, 5)])[0] == 0.0


def test_ego_on_the_goal_of_another_agent_cuts_it_off():
    grid = np.zeros((3, 3), dtype=bool)
    assert labels(grid, [(1, 1), (0, 0)], [(2, 2), (1, 1)])[0] == 1.0


def test_ego_mask_limits_the_label():
    grid = np.zeros((1, 7), dtype=bool)
    positions, goals = [(0, 3), (0, 0)], [(0, 3), (0, 6)]
    assert labels(grid, positions, goals) == [1.0, 0.0]
    assert labels(grid, positions, goals, ego_mask=[False, True]) == [0.0, 0.0]


@pytest.mark.parametrize("fov", [10, 4])
def test_matches_slow_reference_on_random_states(fov):
    rng = np.random.default_rng(11)
    positives = 0
    for _ in range(100):
        height, width = (int(v) for v in rng.integers(2, 13, size=2))
        grid = rng.random((height, width)) < rng.uniform(0.0, 0.4)
        free = np.argwhere(~grid)
        if len(free) < 2:
            continue
        count = int(rng.integers(2, min(len(free), 30) + 1))
        positions = free[rng.choice(len(free), count, replace=False)]
        goals = free[rng.choice(len(free), count, replace=False)]
        threshold = int(rng.integers(1, 11))
        expected = blocking_labels_reference(grid, positions, goals, fov, threshold)
        got = labels(grid, positions, goals, fov=fov, threshold=threshold)
        assert got == expected.tolist(), (grid.astype(int), positions, goals, threshold)
        positives += int(expected.sum())
    assert positives > 20  # the sample really exercises blocking agents


@pytest.mark.parametrize("mode", ["all", "on_goal", "off"])
def test_env_label_modes(mode):
    rng = np.random.default_rng(4)
    instances = [random_like(rng, size) for size in (6, 10, 8)]  # mixed map sizes
    env = make_env(instances=instances, blocking=mode, blocking_threshold=3)
    td = env.reset()
    for _ in range(4):
        td["agents", "action"] = torch.from_numpy(rng.integers(0, 5, size=(3, 8)))
        td = env.step(td)["next"].clone()
        for b, inst in enumerate(instances):
            positions = td["agents", "position"][b].numpy()
            on_goal = (positions == inst.goals).all(axis=1)
            mask = {"all": None, "on_goal": on_goal, "off": np.zeros(8, bool)}[mode]
            expected = blocking_labels_reference(inst.grid, positions, inst.goals, 10, 3, mask)
            assert td["agents", "blocking"][b, :, 0].tolist() == expected.tolist()


def random_like(rng, size: int) -> Instance:
    from cramp.instances import random_instance

    return random_instance(size, 0.3, 8, rng)
