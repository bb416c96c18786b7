"""Cost-to-go observation channels (``EnvConfig.heuristic_channels``; DHC's heuristic maps).

Channel ``4 + k`` for move k in (up, down, left, right) is 1 at the window cells (on the map,
not an obstacle) from which move k shortens the BFS distance to the agent's own goal. Each
test pins the compiled path against a plain-Python BFS and window reading, on random instances
(non-square, mixed sizes in one batch, odd and even views, windows hanging off the map) and on
hand-made corners; the option off must leave everything as it was.
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from cramp.envs import EnvConfig, make_env
from cramp.envs.observe import CHANNEL_HEURISTIC, NUM_CHANNELS, heuristic_table
from cramp.instances import Instance, random_instance
from cramp.models import ModelConfig, build_policy, policy_transforms
from cramp.models.encoder import ObservationEncoder
from cramp.train import config_dir
from cramp.training.config import ConfigError, build_config

MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right: actions 1..4
ON = EnvConfig(heuristic_channels=True, blocking="off")
OFF = EnvConfig(heuristic_channels=False, blocking="off")


def bfs(grid: np.ndarray, source: tuple[int, int]) -> dict[tuple[int, int], int]:
    """Plain 4-connected BFS distances from ``source`` (reachable free cells only)."""
    height, width = grid.shape
    dist = {tuple(source): 0}
    queue = collections.deque([tuple(source)])
    while queue:
        r, c = queue.popleft()
        for dr, dc in MOVES:
            n = (r + dr, c + dc)
            if 0 <= n[0] < height and 0 <= n[1] < width and not grid[n] and n not in dist:
                dist[n] = dist[(r, c)] + 1
                queue.append(n)
    return dist


def reference_heuristic(grid, position, goal, fov) -> np.ndarray:
    """The four cost-to-go planes of one agent's window, read off a fresh BFS cell by cell."""
    dist = bfs(grid, goal)
    top, left = position[0] - fov // 2, position[1] - fov // 2
    out = np.zeros((4, fov, fov), dtype=np.uint8)
    for wr in range(fov):
        for wc in range(fov):
            cell = (top + wr, left + wc)
            if cell not in dist:  # off the map, obstacle, or cut off from the goal
                continue
            for k, (dr, dc) in enumerate(MOVES):
                if dist.get((cell[0] + dr, cell[1] + dc)) == dist[cell] - 1:
                    out[k, wr, wc] = 1
    return out


def reference_primal(grid, positions, goals, i, fov) -> np.ndarray:
    """PRIMAL's four channels of agent i (agents, own goal, visible goals, obstacles)."""
    height, width = grid.shape
    top, left = positions[i][0] - fov // 2, positions[i][1] - fov // 2
    obs = np.zeros((4, fov, fov), dtype=np.uint8)
    for wr in range(fov):
        for wc in range(fov):
            r, c = top + wr, left + wc
            obs[3, wr, wc] = not (0 <= r < height and 0 <= c < width) or grid[r, c]
    for j, (r, c) in enumerate(positions):
        if top <= r < top + fov and left <= c < left + fov:
            obs[0, r - top, c - left] = 1
            if j != i:
                gr = min(max(goals[j][0] - top, 0), fov - 1)
                gc = min(max(goals[j][1] - left, 0), fov - 1)
                obs[2, gr, gc] = 1
    gr, gc = goals[i][0] - top, goals[i][1] - left
    if 0 <= gr < fov and 0 <= gc < fov:
        obs[1, gr, gc] = 1
    return obs


def check_against_reference(td, instances, fov) -> None:
    obs = td["agents", "observation"].numpy()
    positions = td["agents", "position"].numpy()
    assert obs.shape[2:] == (NUM_CHANNELS + 4, fov, fov)
    for b, instance in enumerate(instances):
        grid = np.asarray(instance.grid)
        goals = np.asarray(instance.goals)
        for i in range(instance.num_agents):
            want = reference_heuristic(grid, tuple(positions[b, i]), tuple(goals[i]), fov)
            np.testing.assert_array_equal(obs[b, i, CHANNEL_HEURISTIC:], want, err_msg=f"{b} {i}")
            want = reference_primal(grid, positions[b], goals, i, fov)
            np.testing.assert_array_equal(obs[b, i, :NUM_CHANNELS], want, err_msg=f"{b} {i}")


def random_instances(seed: int, count: int, num_agents: int) -> list[Instance]:
    """Non-square maps of several sizes (one padded buffer), some smaller than the view."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        shape = (int(rng.integers(4, 16)), int(rng.integers(4, 16)))
        density = float(rng.uniform(0.0, 0.4))
        while True:
            try:
                out.append(random_instance(shape, density, num_agents, rng=rng))
                break
            except ValueError:  # too crowded for this map: draw another
                shape = (shape[0] + 1, shape[1] + 1)
    return out


# --------------------------------------------------------------------------- the channels


@pytest.mark.parametrize("fov", [10, 9, 5])
def test_channels_equal_a_plain_bfs_on_random_instances(fov):
    instances = random_instances(fov, 6, 5)
    env = make_env(instances=instances, config=dataclasses.replace(ON, fov=fov), seed=fov)
    td = env.reset()
    check_against_reference(td, instances, fov)
    rng = np.random.default_rng(fov)
    for _ in range(12):  # agents move: windows shift, hang off the map, come back
        td["agents", "action"] = torch.from_numpy(rng.integers(0, 5, size=(6, 5)))
        td = env.step(td)["next"]
        check_against_reference(td, instances, fov)


def test_agents_on_borders_corners_and_cut_off_pockets():
    # 6x7 map; the cells (1, 5) and (0, 6) are walled in, so no goal reaches them: always 0.
    #   col 0 1 2 3 4 5 6
    #   0   0 . . . . # .
    #   1   . . . . # . #
    #   2   . . . . . # .
    #   3   . # # # . . 3
    #   4   . . c . . . d
    #   5   2 . . . . . 1/a      (b = goal of 1 at (0, 0))
    grid = np.zeros((6, 7), dtype=bool)
    grid[0, 5] = grid[1, 4] = grid[1, 6] = grid[2, 5] = True
    grid[3, 1:4] = True
    starts = [(0, 0), (5, 6), (5, 0), (3, 6)]
    goals = [(5, 6), (0, 0), (4, 2), (4, 6)]
    instance = Instance(grid, starts, goals)
    env = make_env(instances=[instance], config=ON)
    td = env.reset()
    check_against_reference(td, [instance], 10)
    obs = td["agents", "observation"][0].numpy()
    # Agent 0 at (0, 0) sits at window cell (5, 5): window rows/cols 0..4 are off the map.
    heuristic = obs[0, CHANNEL_HEURISTIC:]
    assert heuristic[:, :5, :].sum() == 0 and heuristic[:, :, :5].sum() == 0
    assert heuristic[:, 5, 5].tolist() == [0, 1, 0, 1]  # down and right both shorten
    assert heuristic[:, 5 + 3, 5 + 1].sum() == 0  # obstacle (3, 1)
    # Agent 1 at the bottom-right corner (5, 6): window rows 0..9 = map rows 0..9, cols 1..10.
    heuristic = obs[1, CHANNEL_HEURISTIC:]
    assert heuristic[:, 6:, :].sum() == 0 and heuristic[:, :, 6:].sum() == 0  # off the map
    assert heuristic[:, 1, 4].sum() == 0  # the walled-in free cell (1, 5)
    assert heuristic[:, 0, 5].sum() == 0  # the walled-in free cell (0, 6)
    assert heuristic[:, 1, 3].sum() == 0  # obstacle (1, 4)
    assert heuristic[:, 5, 5].tolist() == [1, 0, 1, 0]  # up or left towards (0, 0)
    # Agent 2 at the bottom-left corner (5, 0), goal (4, 2): up and right shorten.
    assert obs[2, CHANNEL_HEURISTIC:, 5, 5].tolist() == [1, 0, 0, 1]
    # Agent 3 at (3, 6), one row above its goal: only down shortens; the goal cell has no move.
    heuristic = obs[3, CHANNEL_HEURISTIC:]
    assert heuristic[:, 5, 5].tolist() == [0, 1, 0, 0]
    assert heuristic[:, 5 + 1, 5].sum() == 0


def test_docs_worked_example():
    # docs/environment.md, "Cost-to-go channels": a 3x5 map, goal (2, 4).
    grid = np.zeros((3, 5), dtype=bool)
    grid[1, 1:3] = True
    instance = Instance(grid, [(0, 0)], [(2, 4)])
    table = heuristic_table(grid[None], np.array([[[2, 4]]]))[0, 0]
    down = [[1, 0, 0, 1, 1], [1, 0, 0, 1, 1], [0, 0, 0, 0, 0]]
    right = [[1, 1, 1, 1, 0], [0, 0, 0, 1, 0], [1, 1, 1, 1, 0]]
    np.testing.assert_array_equal((table >> 1) & 1, down)
    np.testing.assert_array_equal((table >> 3) & 1, right)
    assert not (table & 0b0101).any()  # up, left: never
    obs = make_env(instances=[instance], config=ON).reset()["agents", "observation"][0, 0]
    # The agent at (0, 0) is window cell (5, 5): map rows 0..2 / cols 0..4 are window 5..7 / 5..9.
    np.testing.assert_array_equal(obs[CHANNEL_HEURISTIC + 1, 5:8, 5:10].numpy(), down)
    np.testing.assert_array_equal(obs[CHANNEL_HEURISTIC + 3, 5:8, 5:10].numpy(), right)
    assert obs[CHANNEL_HEURISTIC:].sum() == np.sum(down) + np.sum(right)


def test_table_is_built_once_per_episode_and_only_for_reset_envs():
    instances = random_instances(3, 4, 3)
    env = make_env(instances=instances, config=ON)
    env.reset()
    world = env.world
    table = world.heuristic
    assert table is not None and table.shape[:2] == (4, 3)
    before = table.copy()
    rng = np.random.default_rng(0)
    td = env.reset()
    for _ in range(5):
        td["agents", "action"] = torch.from_numpy(rng.integers(0, 5, size=(4, 3)))
        td = env.step(td)["next"]
    assert world.heuristic is table  # steps never rebuild it
    np.testing.assert_array_equal(table, before)
    # A partial reset rebuilds only the reset envs (in place); the others keep theirs.
    table[1] = 0xFF
    table[2] = 0xFF
    mask = torch.tensor([False, True, False, False])
    env.reset(td.set("_reset", mask.unsqueeze(-1)))
    np.testing.assert_array_equal(table[1], before[1])
    assert (table[2] == 0xFF).all()
    np.testing.assert_array_equal(table[[0, 3]], before[[0, 3]])


def test_heuristic_table_bits_match_the_bfs():
    rng = np.random.default_rng(11)
    grid = rng.random((7, 9)) < 0.3
    free = np.argwhere(~grid)
    goals = free[rng.choice(len(free), 4, replace=False)]
    table = heuristic_table(grid[None], goals[None])[0]
    for i, goal in enumerate(goals):
        dist = bfs(grid, tuple(goal))
        for r in range(grid.shape[0]):
            for c in range(grid.shape[1]):
                want = 0
                if (r, c) in dist:
                    for k, (dr, dc) in enumerate(MOVES):
                        if dist.get((r + dr, c + dc)) == dist[(r, c)] - 1:
                            want |= 1 << k
                assert table[i, r, c] == want, (i, r, c)


def test_growing_maps_rebuild_the_table():
    """A sampler whose maps grow: the padded buffers are reallocated and so is the table."""
    small = random_instances(5, 1, 2)[0]
    big = random_instance((14, 17), 0.2, 2, rng=np.random.default_rng(1))

    class Growing:
        num_agents = 2

        def __init__(self) -> None:
            self.calls = 0

        def sample(self, env_index, rng):
            self.calls += 1
            return small if self.calls <= 2 else big

    env = make_env(num_envs=2, sampler=Growing(), config=ON)
    td = env.reset()  # both envs play the small map
    check_against_reference(td, [small, small], 10)
    td = env.reset(td.set("_reset", torch.tensor([[True], [False]])))  # env 0 grows the buffers
    assert env.world.heuristic.shape[2:] == (14, 17)
    check_against_reference(td, [big, small], 10)


# ------------------------------------------------------------------------ the goal vector


def test_goal_vector_magnitude_is_normalised_by_height_plus_width():
    instances = random_instances(7, 5, 4)
    on = make_env(instances=instances, config=ON).reset()
    off = make_env(instances=instances, config=OFF).reset()
    got, plain = on["agents", "goal_vector"].numpy(), off["agents", "goal_vector"].numpy()
    positions, goals = on["agents", "position"].numpy(), on["agents", "goal"].numpy()
    for b, instance in enumerate(instances):
        height, width = np.asarray(instance.grid).shape
        for i in range(instance.num_agents):
            dr, dc = goals[b, i] - positions[b, i]
            mag = float(np.hypot(dr, dc))
            want = [dr / mag, dc / mag, mag / (height + width)] if mag else [0.0, 0.0, 0.0]
            np.testing.assert_allclose(got[b, i], want, rtol=1e-6, atol=0)
            assert 0.0 <= got[b, i, 2] < 1.0
    np.testing.assert_array_equal(got[..., :2], plain[..., :2])  # directions unchanged


def test_goal_vector_worked_example():
    # docs/environment.md: at (10, 10) with goal (2, 16), mag = 10 -> 10 / (20 + 30) = 0.2.
    grid = np.zeros((20, 30), dtype=bool)
    instance = Instance(grid, [(10, 10)], [(2, 16)])
    td = make_env(instances=[instance], config=ON).reset()
    np.testing.assert_allclose(td["agents", "goal_vector"][0, 0].numpy(), [-0.8, 0.6, 0.2],
                               rtol=1e-6)


# -------------------------------------------------------------------------- option off


def test_option_off_is_the_default_and_unchanged():
    assert EnvConfig().heuristic_channels is False
    assert EnvConfig().observation_channels == 4 and ON.observation_channels == 8
    instances = random_instances(9, 4, 5)
    on_env = make_env(instances=instances, config=ON)
    off_env = make_env(instances=instances, config=OFF)
    default_env = make_env(instances=instances, blocking="off")
    assert off_env.world.heuristic is None
    tds = [env.reset() for env in (on_env, off_env, default_env)]
    rng = np.random.default_rng(2)
    for _ in range(10):
        on_td, off_td, default_td = tds
        assert off_td["agents", "observation"].shape == (4, 5, 4, 10, 10)
        for key in off_td.keys(include_nested=True, leaves_only=True):
            assert torch.equal(off_td[key], default_td[key]), key
        assert torch.equal(on_td["agents", "observation"][:, :, :NUM_CHANNELS],
                           off_td["agents", "observation"])
        for key in ("action_mask", "neighbor_index", "neighbor_weight", "position"):
            assert torch.equal(on_td["agents", key], off_td["agents", key]), key
        # Without the option the magnitude is the plain Euclidean distance.
        delta = (off_td["agents", "goal"] - off_td["agents", "position"]).double()
        torch.testing.assert_close(off_td["agents", "goal_vector"][..., 2],
                                   delta.norm(dim=-1).float(), rtol=0, atol=0)
        for b, instance in enumerate(instances):
            positions = off_td["agents", "position"][b].numpy()
            for i in range(instance.num_agents):
                want = reference_primal(np.asarray(instance.grid), positions,
                                        np.asarray(instance.goals), i, 10)
                np.testing.assert_array_equal(off_td["agents", "observation"][b, i].numpy(),
                                              want)
        actions = torch.from_numpy(rng.integers(0, 5, size=(4, 5)))
        tds = [env.step(td.set(("agents", "action"), actions))["next"]
               for env, td in zip((on_env, off_env, default_env), tds, strict=True)]


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_specs_follow_the_option(system):
    for config, channels in ((ON, 8), (OFF, 4)):
        env = make_env(instances=random_instances(4, 3, 3), config=config,
                       collision_system=system)
        spec = env.observation_spec["agents", "observation"]
        assert spec.shape == (3, 3, channels, 10, 10)
        check_env_specs(env)


def test_invalid_flag_is_reported():
    with pytest.raises(ValueError, match="heuristic_channels must be a bool"):
        EnvConfig(heuristic_channels="yes").validate()


# ------------------------------------------------------------------------------ the model

TINY8 = ModelConfig(observation_channels=8, conv_channels=(4, 8), goal_embedding=4,
                    feature_dim=16, lstm_hidden=16, gnn_dims=(8,), head_hidden=(16,))


def test_encoder_reads_eight_channels_from_the_env():
    td = make_env(instances=random_instances(6, 2, 3), config=ON).reset()
    encoder = ObservationEncoder((4, 8), 4, 16, observation_channels=8)
    features = encoder(td["agents", "observation"], td["agents", "goal_vector"])
    assert features.shape == (2, 3, 16)
    with pytest.raises(ValueError, match="observation_channels"):
        ObservationEncoder((4, 8), 4, 16)(td["agents", "observation"], td["agents", "goal_vector"])


def test_model_with_eight_channels_acts_on_the_env():
    assert ModelConfig().observation_channels == 4
    TINY8.validate()
    with pytest.raises(ValueError, match="model.observation_channels"):
        dataclasses.replace(TINY8, observation_channels=0).validate()
    modules = build_policy(TINY8, 3)
    encoders = [m for m in modules.network.modules() if isinstance(m, ObservationEncoder)]
    assert encoders[0].observation_shape[0] == 8
    env = TransformedEnv(make_env(instances=random_instances(8, 2, 3), config=ON),
                         policy_transforms(TINY8, 3))
    with torch.no_grad():
        rollout = env.rollout(4, modules.policy, break_when_any_done=False)
    assert rollout["agents", "observation"].shape == (2, 4, 3, 8, 10, 10)
    assert rollout["agents", "action"].shape == (2, 4, 3)


# ------------------------------------------------------------------------- training config


def _compose(*overrides: str):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def test_training_config_reports_a_channel_mismatch_naming_both_keys():
    for overrides in (["env.heuristic_channels=true"], ["model.observation_channels=8"],
                      ["env.heuristic_channels=true", "model=cramp"]):
        with pytest.raises(ConfigError) as info:
            build_config(_compose(*overrides))
        text = str(info.value)
        assert "model.observation_channels" in text and "env.heuristic_channels" in text, text
    cfg = build_config(_compose("env.heuristic_channels=true", "model.observation_channels=8"))
    assert cfg.env.heuristic_channels and cfg.env.rules().heuristic_channels
    assert cfg.model.observation_channels == 8
    paper = build_config(_compose("experiment=paper"))
    assert paper.env.heuristic_channels is False and paper.model.observation_channels == 4
