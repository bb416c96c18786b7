"""Reward vectors (Paper III-E), collision counters and episode flags through make_env."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cramp import Instance
from cramp.envs import RewardConfig, make_env


def parse(text: str) -> np.ndarray:
    rows = [line.split() for line in text.strip().splitlines()]
    return np.array([[cell == "#" for cell in row] for row in rows], dtype=bool)


def step(env, td, actions):
    td["agents", "action"] = torch.tensor([actions], dtype=torch.int64)
    out = env.step(td)
    return out["next"]


def terms(out) -> dict[str, list[float]]:
    names = ("move", "collision", "stay", "team", "crowd")
    return {n: out["agents", "reward_terms", n][0, :, 0].tolist() for n in names}


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_reward_vectors_in_a_corridor(system):
    # Row 0:  A0 g0 A2 g2 A1/g1    (A1 already sits on its goal at the right end)
    grid = np.zeros((1, 5), dtype=bool)
    instance = Instance(grid, [(0, 0), (0, 4), (0, 2)], [(0, 1), (0, 4), (0, 3)])
    env = make_env(instances=[instance], collision_system=system, blocking="off",
                   reward={"crowd_enabled": False})
    td = env.reset()
    # Step 1: A0 moves onto its goal, A1 runs off the map (bounds collision), A2 stays off goal.
    out = step(env, td, [4, 4, 0])
    got = terms(out)
    assert got["move"] == pytest.approx([-0.3, 0.0, 0.0])
    assert got["collision"] == [0.0, -2.0, 0.0]
    assert got["stay"] == [0.0, 0.0, -0.5]
    assert got["team"] == [0.0, 0.0, 0.0]
    assert got["crowd"] == [0.0, 0.0, 0.0]
    assert out["agents", "reward"][0, :, 0].tolist() == pytest.approx([-0.3, -2.0, -0.5])
    assert out["agents", "collisions"][0].tolist() == [[0, 0, 0], [0, 0, 1], [0, 0, 0]]
    assert out["agents", "moved"][0, :, 0].tolist() == [True, False, False]
    assert out["episode_collisions"][0].tolist() == [0, 0, 1]
    assert out["episode_moves"][0, 0].item() == 2
    assert not out["done"].item()
    # Step 2: A0 and A1 stay on their goals (0 each), A2 reaches its goal: all on goal, team +20.
    out = step(env, out.clone(), [0, 0, 4])
    got = terms(out)
    assert got["stay"] == [0.0, 0.0, 0.0]
    assert got["team"] == [20.0, 20.0, 20.0]
    assert out["agents", "reward"][0, :, 0].tolist() == pytest.approx([20.0, 20.0, 19.7])
    assert out["terminated"].item() and out["done"].item() and not out["truncated"].item()
    assert out["agents", "terminated"].all() and out["agents", "done"].all()
    assert out["agents", "on_goal"].all()
    assert out["step_count"].item() == 2


def test_collision_types_and_disabled_terms():
    # A0 walks into the obstacle, A1 into A0 (priority: occupied), A2 off the map.
    grid = parse(
        """
        . # .
        . . .
        """
    )
    instance = Instance(grid, [(0, 0), (1, 0), (1, 2)], [(1, 1), (0, 2), (1, 0)])
    weights = RewardConfig(collision_enabled=False, stay_enabled=False)
    env = make_env(instances=[instance], blocking="off", reward=weights)
    td = env.reset()
    out = step(env, td, [4, 1, 2])
    assert out["agents", "collisions"][0].tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 1]]
    assert out["episode_collisions"][0].tolist() == [1, 1, 1]
    # Disabled terms are emitted as zeros and left out of the total.
    assert terms(out)["collision"] == [0.0, 0.0, 0.0]
    assert out["agents", "reward"][0, :, 0].tolist() == [0.0, 0.0, 0.0]


def test_truncation_at_max_steps():
    grid = np.zeros((3, 3), dtype=bool)
    instance = Instance(grid, [(0, 0)], [(2, 2)])
    env = make_env(instances=[instance], max_steps=3, blocking="off")
    td = env.reset()
    for expected in (False, False, True):
        td = step(env, td, [0]).clone()
        assert td["truncated"].item() is expected
        assert td["done"].item() is expected
        assert not td["terminated"].item()
