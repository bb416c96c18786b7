"""Crowd density, zeta and the crowd-aware reward, incl. the paper's worked example (III-E)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cramp import Instance
from cramp.envs import make_env
from cramp.envs.crowd import crowd_density, crowd_reward, crowd_zeta
from cramp.envs.observe import pad_world


def parse(text: str) -> np.ndarray:
    rows = [line.split() for line in text.strip().splitlines()]
    return np.array([[cell == "#" for cell in row] for row in rows], dtype=bool)


def densities(grid: np.ndarray, positions) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.int64)[None]
    walls, occupancy = pad_world(
        grid[None], np.array([grid.shape[0]]), np.array([grid.shape[1]]), positions, 10
    )
    return crowd_density(walls, occupancy, 10, positions, 5)[0]


# Scenario 1 (agent 6 of the paper's figure, here agent 0): at (4, 4) its 5x5 window (rows 2..6,
# cols 2..6) has 13 free cells and 5 agents (itself included; agents 5 and 6 at row 1 are
# outside). It moves right to (4, 5) while agents 5 and 6 step down into the window: the new
# window (cols 3..7; column 7 is wall) has 8 free cells and 7 agents.  5/13 -> 7/8.
ENTER_GRID = parse(
    """
    . . . . . . . . . .
    . . . . . . . . . .
    . . . . . # # # . .
    . . . # . . # # . .
    . . . # . . # # . .
    . . . # . . # # . .
    . . . # # # # # . .
    . . . . . . . . . .
    . . . . . . . . . .
    """
)
ENTER_BEFORE = [(4, 4), (3, 4), (3, 5), (5, 4), (5, 5), (1, 3), (1, 4)]
ENTER_AFTER = [(4, 5), (3, 4), (3, 5), (5, 4), (5, 5), (2, 3), (2, 4)]
ENTER_ACTIONS = [4, 0, 0, 0, 0, 2, 2]

# Scenario 2 (agent 8 of the figure, here agent 0): at (4, 5) its window (cols 3..7) holds 5
# free cells and 4 agents; it moves left to (4, 4), where the window (cols 2..6) holds 8 free
# cells and 5 agents (agent 4 at (3, 2) comes into view).  4/5 -> 5/8.
LEAVE_GRID = parse(
    """
    . . . . . . . . . .
    . . . . . . . . . .
    . . . # # # # # . .
    . . . # . . # # . .
    . . . # . . # # . .
    . . # # # . # # . .
    . . # # # # # # . .
    . . . . . . . . . .
    . . . . . . . . . .
    """
)
LEAVE_BEFORE = [(4, 5), (3, 4), (3, 5), (5, 5), (3, 2)]
LEAVE_AFTER = [(4, 4), (3, 4), (3, 5), (5, 5), (3, 2)]
LEAVE_ACTIONS = [3, 0, 0, 0, 0]


def test_worked_example_densities():
    assert densities(ENTER_GRID, ENTER_BEFORE)[0] == pytest.approx(5 / 13)
    assert densities(ENTER_GRID, ENTER_AFTER)[0] == pytest.approx(7 / 8)
    assert densities(LEAVE_GRID, LEAVE_BEFORE)[0] == pytest.approx(4 / 5)
    assert densities(LEAVE_GRID, LEAVE_AFTER)[0] == pytest.approx(5 / 8)


def test_worked_example_rewards_from_kernel():
    zeta = np.array([0.75])
    moved = np.array([[True]])
    enter = crowd_reward(np.array([[5 / 13]]), np.array([[7 / 8]]), moved, zeta, 0.5)
    leave = crowd_reward(np.array([[4 / 5]]), np.array([[5 / 8]]), moved, zeta, 0.5)
    assert enter[0, 0] == -0.5 and leave[0, 0] == 0.5
    # Staying crowded, staying sparse, or not changing cell pays nothing.
    assert crowd_reward(np.array([[0.8]]), np.array([[0.9]]), moved, zeta, 0.5)[0, 0] == 0
    assert crowd_reward(np.array([[0.1]]), np.array([[0.2]]), moved, zeta, 0.5)[0, 0] == 0
    still = crowd_reward(np.array([[0.1]]), np.array([[0.9]]), ~moved, zeta, 0.5)
    assert still[0, 0] == 0
    # The boundaries: density == zeta counts as crowded.
    assert crowd_reward(np.array([[0.5]]), np.array([[0.75]]), moved, zeta, 0.5)[0, 0] == -0.5
    assert crowd_reward(np.array([[0.75]]), np.array([[0.5]]), moved, zeta, 0.5)[0, 0] == 0.5


@pytest.mark.parametrize("system", ["priority", "soft"])
@pytest.mark.parametrize(
    ("grid", "before", "after", "actions", "expected"),
    [
        (ENTER_GRID, ENTER_BEFORE, ENTER_AFTER, ENTER_ACTIONS, -0.5),
        (LEAVE_GRID, LEAVE_BEFORE, LEAVE_AFTER, LEAVE_ACTIONS, 0.5),
    ],
    ids=["enter", "leave"],
)
def test_worked_example_through_the_env(system, grid, before, after, actions, expected):
    instance = Instance(grid, before, before)
    env = make_env(
        instances=[instance], collision_system=system, blocking="off",
        reward={"zeta_base": 0.75, "zeta_max": 0.75},
    )
    td = env.reset()
    np.testing.assert_allclose(
        td["agents", "crowd_density"][0, :, 0].numpy(), densities(grid, before), rtol=1e-6
    )
    td["agents", "action"] = torch.tensor([actions])
    out = env.step(td)["next"]
    assert out["agents", "position"][0].tolist() == [list(p) for p in after]
    assert out["agents", "reward_terms", "crowd"][0, 0, 0].item() == expected
    # Agents that did not change cell earn no crowd term.
    stayed = torch.tensor(actions) == 0
    assert (out["agents", "reward_terms", "crowd"][0, stayed] == 0).all()


def test_zeta_formula():
    # 20x20 at density 0.3 has F = 280 free cells; with 8 agents zeta = 0.7 + 8 / 272.
    zeta = crowd_zeta(8, np.array([280.0]), 0.7, 1.0)
    assert zeta[0] == pytest.approx(0.7 + 8 / 272)
    # Capped at zeta_max, and zeta_max when the map is saturated (F - A <= 0).
    assert crowd_zeta(100, np.array([150.0]), 0.7, 1.0)[0] == 1.0
    assert crowd_zeta(10, np.array([10.0, 5.0]), 0.7, 0.9).tolist() == [0.9, 0.9]


def test_env_zeta_uses_instance_free_cells():
    grid = np.zeros((6, 6), dtype=bool)
    grid[0, :4] = True  # 32 free cells
    instance = Instance(grid, [(5, 0), (5, 1)], [(5, 5), (4, 4)])
    env = make_env(instances=[instance], blocking="off")
    env.reset()
    assert env.world.zeta[0] == pytest.approx(0.7 + 2 / 30)


def test_off_map_cells_are_not_counted():
    # In a corner, the 5x5 window covers only 3x3 on-map cells.
    grid = np.zeros((6, 6), dtype=bool)
    grid[1, 1] = True
    value = densities(grid, [(0, 0), (2, 2), (5, 5)])
    assert value[0] == pytest.approx(2 / 8)  # cells (0..2, 0..2) minus the obstacle
    assert value[2] == pytest.approx(1 / 9)


def test_env_crowd_term_matches_crowd_reward_on_random_steps():
    env = make_env(num_envs=3, num_agents=12, size=7, density=0.1, seed=2, blocking="off",
                   reward={"zeta_base": 0.3, "zeta_max": 0.5})
    td = env.reset()
    rng = np.random.default_rng(0)
    nonzero = 0
    for _ in range(20):
        before = td["agents", "crowd_density"][..., 0].double().numpy()
        td["agents", "action"] = torch.from_numpy(rng.integers(0, 5, size=(3, 12)))
        out = env.step(td)["next"]
        expected = crowd_reward(
            before, out["agents", "crowd_density"][..., 0].double().numpy(),
            out["agents", "moved"][..., 0].numpy(), env.world.zeta, 0.5,
        )
        got = out["agents", "reward_terms", "crowd"][..., 0].numpy()
        np.testing.assert_array_equal(got, expected.astype(np.float32))
        nonzero += int((got != 0).sum())
        td = out.clone()
    assert nonzero > 0
