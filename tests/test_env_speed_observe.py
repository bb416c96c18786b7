"""The unlabelled step's observation path (docs/performance.md, "Unlabelled step, plain
loop"): the `GridWorld` no longer passes the per-episode obstacle-window table, so every
step reads the obstacle channel from the padded map.

That path is pinned to the literal per-agent rules of `test_env_perf_equivalence` on maps
wider and more crowded than that module's (the bounded neighbour list overflows and ties
abound, odd and even views up to 64 cells) and to the table path; the env's steps without the
table are pinned to the same steps with it, through resets; and the step's outputs must stay
fresh memory (nothing a step returns shares memory with, or is overwritten by, a later step).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tests.test_env_perf_equivalence import reference_agent
from torchrl.envs.utils import step_mdp

from cramp.envs import make_env
from cramp.envs.crowd import window_free_cells
from cramp.envs.observe import observe_agents, pad_world, wall_windows


def crowded_batch(rng: np.random.Generator, num_envs: int, num_agents: int, max_side: int):
    """Maps of random (non-square) sizes between 70 % and all of ``max_side`` in one padded
    buffer, up to 30 % obstacles, distinct agent cells and goals."""
    low = max(1, (7 * max_side) // 10)
    heights = rng.integers(low, max_side + 1, size=num_envs)
    widths = rng.integers(low, max_side + 1, size=num_envs)
    obstacles = np.ones((num_envs, max_side, max_side), dtype=bool)
    positions = np.zeros((num_envs, num_agents, 2), dtype=np.int64)
    goals = np.zeros((num_envs, num_agents, 2), dtype=np.int64)
    for b in range(num_envs):
        height, width = int(heights[b]), int(widths[b])
        grid = rng.random((height, width)) < rng.uniform(0.0, 0.3)
        free = np.argwhere(~grid)
        assert len(free) >= num_agents, "map too small for the agents"
        obstacles[b, :height, :width] = grid
        positions[b] = free[rng.choice(len(free), num_agents, replace=False)]
        goals[b] = free[rng.choice(len(free), num_agents, replace=False)]
    return obstacles, heights.astype(np.int64), widths.astype(np.int64), positions, goals


@pytest.mark.parametrize(
    ("fov", "max_neighbors", "crowd_window", "max_side", "num_agents"),
    [
        (10, 8, 5, 70, 250),
        (10, 3, 5, 60, 250),  # the bounded neighbour list overflows on almost every agent
        (7, 2, 3, 64, 200),
        (11, 30, 5, 50, 200),  # more neighbour slots than agents in most windows
        (8, 4, 5, 40, 120),  # obstacle rows copied as exactly one 8-byte word
        (17, 6, 5, 40, 120),  # two words per row and an overlapping third
        (1, 1, 1, 12, 50),
        (63, 4, 5, 30, 40),
        (64, 4, 5, 30, 40),
    ],
)
def test_observe_agents_without_the_table_equals_the_rules(
    fov, max_neighbors, crowd_window, max_side, num_agents
):
    rng = np.random.default_rng(fov * 1000 + max_neighbors * 10 + max_side)
    obstacles, heights, widths, positions, goals = crowded_batch(rng, 3, num_agents, max_side)
    prev_action = rng.integers(0, 5, size=positions.shape[:2])
    margin = max(fov, crowd_window)
    walls, occupancy = pad_world(obstacles, heights, widths, positions, margin)
    crowd_free = window_free_cells(walls, margin, crowd_window)
    got = observe_agents(walls, occupancy, margin, positions, goals, prev_action, fov,
                         max_neighbors, None, crowd_free, crowd_window)
    if fov % 2 == 0:  # the table path (even views only) gives the same arrays
        table = observe_agents(walls, occupancy, margin, positions, goals, prev_action, fov,
                               max_neighbors, wall_windows(walls, margin, fov), crowd_free,
                               crowd_window)
        for key, value in table.items():
            np.testing.assert_array_equal(got[key], value, err_msg=key)
    for b in range(len(positions)):
        grid = obstacles[b, :heights[b], :widths[b]]
        # A sample of the agents: the literal rules are slow on crowds this big.
        for i in rng.choice(positions.shape[1], 25, replace=False):
            want = reference_agent(grid, positions[b], goals[b], prev_action[b], i, fov,
                                   max_neighbors, crowd_window)
            for key, value in want.items():
                np.testing.assert_array_equal(got[key][b, i], value, err_msg=f"{key} {b} {i}")



@pytest.mark.parametrize("dtype", [np.bool_, np.int32, np.int64, np.float64])
@pytest.mark.parametrize("fov", [7, 8, 10, 17])
def test_walls_of_any_dtype_give_the_uint8_observation(dtype, fov):
    """The obstacle rows are copied as bytes (8-byte words from fov 8 on): walls of another
    dtype must be read as their 0/1 values, not as raw bytes."""
    rng = np.random.default_rng(fov)
    obstacles, heights, widths, positions, goals = crowded_batch(rng, 2, 12, 20)
    walls, occupancy = pad_world(obstacles, heights, widths, positions, fov)
    prev_action = rng.integers(0, 5, size=positions.shape[:2])
    want = observe_agents(walls, occupancy, fov, positions, goals, prev_action, fov, 4)
    got = observe_agents(walls.astype(dtype), occupancy, fov, positions, goals, prev_action,
                         fov, 4)
    for key, value in want.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)

def test_step_outputs_never_alias_earlier_steps():
    """TorchRL keeps every step's output (rollouts stack them): in the plain ``step_mdp``
    loop, no step may overwrite or share the memory of what an earlier step returned."""
    env = make_env(num_envs=3, num_agents=6, size=9, density=0.2, seed=1, blocking="off")
    td = env.reset()
    generator = torch.Generator().manual_seed(0)
    held, copies, seen = [], [], set()
    for _ in range(5):
        td.set(("agents", "action"), torch.randint(0, 5, (3, 6), generator=generator))
        stepped = env.step(td)
        out = stepped["next"]
        pointers = {value.untyped_storage().data_ptr() for value in out.values(True, True)}
        assert not pointers & seen, "a step reuses an earlier step's memory"
        seen |= pointers
        held.append(out)
        copies.append(out.clone())
        td = step_mdp(stepped)
    for out, copy in zip(held, copies, strict=True):
        for key, value in copy.items(True, True):
            torch.testing.assert_close(out[key], value, rtol=0, atol=0, msg=str(key))


def test_env_step_without_the_table_equals_the_step_with_it(monkeypatch):
    """Two envs on the same instances and actions, one given the obstacle-window table as the
    previous `GridWorld` did: every output of every step is the same."""
    import cramp.envs.simulator as simulator

    plain = make_env(num_envs=4, num_agents=12, size=12, density=0.3, seed=3, blocking="off",
                     max_steps=6)
    tabled = make_env(num_envs=4, num_agents=12, size=12, density=0.3, seed=3, blocking="off",
                      max_steps=6)
    observe = simulator.observe_agents

    def with_table(walls, occupancy, margin, positions, goals, prev_action, fov, n, windows,
                   *rest):
        assert windows is None
        return observe(walls, occupancy, margin, positions, goals, prev_action, fov, n,
                       wall_windows(walls, margin, fov), *rest)

    td_plain = plain.reset()
    monkeypatch.setattr(simulator, "observe_agents", with_table)
    td_tabled = tabled.reset()
    monkeypatch.setattr(simulator, "observe_agents", observe)
    generator = torch.Generator().manual_seed(1)
    for _ in range(8):  # past max_steps: the resets take both paths too
        action = torch.randint(0, 5, (4, 12), generator=generator)
        td_plain.set(("agents", "action"), action)
        td_tabled.set(("agents", "action"), action)
        _, td_plain = plain.step_and_maybe_reset(td_plain)
        monkeypatch.setattr(simulator, "observe_agents", with_table)
        _, td_tabled = tabled.step_and_maybe_reset(td_tabled)
        monkeypatch.setattr(simulator, "observe_agents", observe)
        for key, value in td_plain.items(True, True):
            torch.testing.assert_close(td_tabled[key], value, rtol=0, atol=0, msg=str(key))
