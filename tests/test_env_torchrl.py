"""make_env / CrampEnv: specs, seeding, partial resets, batching, invariants, factories."""

from __future__ import annotations

import functools
import multiprocessing
import pickle

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from cramp.envs import EnvConfig, make_env
from cramp.instances import random_instance


def mixed_instances(count: int, num_agents: int, seed: int):
    rng = np.random.default_rng(seed)
    sizes = [6, 9, 7, 12, 8, 10][:count]
    return [random_instance(size, 0.2, num_agents, rng) for size in sizes]


def run_actions(env, actions: np.ndarray) -> list:
    """Step ``env`` through ``actions [T, B, A]`` without auto-reset; return every output."""
    td = env.reset()
    outputs = [td.clone()]
    for t in range(actions.shape[0]):
        td["agents", "action"] = torch.from_numpy(actions[t])
        td = env.step(td)["next"].clone()
        outputs.append(td)
    return outputs


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_check_env_specs_random(system):
    env = make_env(num_envs=3, num_agents=6, size=10, density=0.3, seed=0, max_steps=16,
                   collision_system=system, device="cpu")
    assert env.batch_size == torch.Size([3])
    check_env_specs(env, seed=0)


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_check_env_specs_mixed_map_sizes(system):
    env = make_env(instances=mixed_instances(4, 5, seed=1), max_steps=8, collision_system=system)
    check_env_specs(env, seed=1)
    td = env.reset()
    assert td["agents", "observation"].shape == (4, 5, 4, 10, 10)
    assert td["agents", "observation"].dtype == torch.uint8
    assert td["agents", "neighbor_index"].shape == (4, 5, 8)


def test_fixed_instances_reset_to_their_own_instance():
    instances = mixed_instances(3, 4, seed=2)
    env = make_env(instances=instances, max_steps=4)
    for _ in range(2):
        td = env.reset()
        for b, inst in enumerate(instances):
            assert td["agents", "position"][b].tolist() == inst.starts.tolist()
            assert td["agents", "goal"][b].tolist() == inst.goals.tolist()
        td["agents", "action"] = torch.randint(0, 5, (3, 4))
        env.step(td)


def test_seeding_is_deterministic_and_independent_of_batch_size():
    actions = np.random.default_rng(0).integers(0, 5, size=(12, 4, 6))
    first = run_actions(make_env(num_envs=4, num_agents=6, size=10, seed=3), actions)
    second = run_actions(make_env(num_envs=4, num_agents=6, size=10, seed=3), actions)
    for a, b in zip(first, second, strict=True):
        assert (a == b).all()
    other = make_env(num_envs=4, num_agents=6, size=10, seed=4).reset()
    assert not torch.equal(other["agents", "position"], first[0]["agents", "position"])
    # Env b's episodes depend on (seed, b) only.
    small = make_env(num_envs=2, num_agents=6, size=10, seed=3).reset()
    assert torch.equal(small["agents", "position"], first[0]["agents", "position"][:2])
    # set_seed restarts the streams like a fresh env with that seed.
    env = make_env(num_envs=4, num_agents=6, size=10, seed=99)
    env.reset()
    env.set_seed(3)
    assert torch.equal(env.reset()["agents", "position"], first[0]["agents", "position"])


def test_partial_reset_only_touches_selected_envs():
    instances = mixed_instances(4, 4, seed=5)
    env = make_env(instances=instances, max_steps=100, blocking="off")
    td = env.reset()
    rng = np.random.default_rng(1)
    for _ in range(5):
        td["agents", "action"] = torch.from_numpy(rng.integers(0, 5, size=(4, 4)))
        td = env.step(td)["next"].clone()
    before = td.clone()
    mask = torch.tensor([True, False, True, False])
    # As the collectors do: the current data plus the root "_reset" mask.
    after = env.reset(before.clone().set("_reset", mask.reshape(4, 1)))
    for b in range(4):
        if mask[b]:
            assert after["step_count"][b].item() == 0
            assert after["episode_moves"][b].item() == 0
            assert after["agents", "position"][b].tolist() == instances[b].starts.tolist()
        else:
            assert after["step_count"][b].item() == 5
            assert torch.equal(after["agents", "position"][b], before["agents", "position"][b])
            assert torch.equal(after["agents", "observation"][b],
                               before["agents", "observation"][b])
    assert env.world.step_count.tolist() == [0, 5, 0, 5]


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_batched_equals_single_envs(system):
    instances = mixed_instances(4, 6, seed=7)
    actions = np.random.default_rng(2).integers(0, 5, size=(15, 4, 6))
    batched = run_actions(
        make_env(instances=instances, collision_system=system, max_steps=10), actions
    )
    for b, inst in enumerate(instances):
        single = run_actions(
            make_env(instances=[inst], collision_system=system, max_steps=10),
            np.ascontiguousarray(actions[:, b : b + 1]),
        )
        for t, (x, y) in enumerate(zip(batched, single, strict=True)):
            assert (x[b : b + 1] == y).all(), f"env {b} differs at step {t}"


def _check_invariants(grid_of, prev, out, actions):
    positions = out["agents", "position"].numpy()
    old = prev["agents", "position"].numpy()
    moved = out["agents", "moved"][..., 0].numpy()
    collisions = out["agents", "collisions"].numpy()
    for b in range(positions.shape[0]):
        grid = grid_of(b)
        height, width = grid.shape
        cells = [tuple(p) for p in positions[b]]
        assert len(set(cells)) == len(cells), "two agents share a cell"
        for r, c in cells:
            assert 0 <= r < height and 0 <= c < width and not grid[r, c]
        step = np.abs(positions[b] - old[b]).sum(axis=1)
        assert (step <= 1).all()
        assert ((step == 1) == moved[b]).all()
        old_cells = {tuple(p): i for i, p in enumerate(old[b])}
        for i, cell in enumerate(cells):
            j = old_cells.get(cell)
            if j is not None and j != i:
                assert tuple(positions[b, j]) != tuple(old[b, i]), "swap"
        acted = actions[b] != 0
        assert (collisions[b].sum(axis=1) == (acted & ~moved[b])).all()
        assert not moved[b][~acted].any()
    delta = out["episode_collisions"] - prev["episode_collisions"]
    assert torch.equal(delta, out["agents", "collisions"].sum(dim=1))
    moves = out["episode_moves"][:, 0] - prev["episode_moves"][:, 0]
    assert moves.tolist() == (actions != 0).sum(axis=1).tolist()
    assert torch.equal(out["step_count"], prev["step_count"] + 1)


_ENVS: dict[str, object] = {}


def _crowded_env(system: str):
    # Tiny crowded maps so every rule of both systems is exercised.
    if system not in _ENVS:
        _ENVS[system] = make_env(num_envs=4, num_agents=10, size=6, density=0.2, seed=0,
                                 max_steps=1000, collision_system=system, blocking="off")
    return _ENVS[system]


@given(
    system=st.sampled_from(["priority", "soft"]),
    seed=st.integers(0, 2**16),
    actions=st.lists(
        st.lists(st.lists(st.integers(0, 4), min_size=10, max_size=10), min_size=4, max_size=4),
        min_size=1, max_size=6,
    ),
)
def test_invariants_after_any_step(system, seed, actions):
    env = _crowded_env(system)
    env.set_seed(seed)
    td = env.reset()
    world = env.world

    def grid_of(b):
        return world.obstacles[b, : world.heights[b], : world.widths[b]]

    for step_actions in actions:
        acts = np.array(step_actions, dtype=np.int64)
        td["agents", "action"] = torch.from_numpy(acts)
        out = env.step(td)["next"]
        _check_invariants(grid_of, td, out, acts)
        td = out.clone()


def test_outputs_are_not_views_of_reused_buffers():
    env = make_env(num_envs=2, num_agents=4, size=8, seed=0)
    td = env.reset()
    kept = td.clone()
    held = td["agents", "position"]
    td["agents", "action"] = torch.full((2, 4), 4)
    env.step(td)
    for _ in range(3):
        td = env.step(td)["next"]
        td["agents", "action"] = torch.randint(0, 5, (2, 4))
    assert torch.equal(held, kept["agents", "position"])


def test_config_errors_are_reported_together():
    with pytest.raises(ValueError) as info:
        make_env(num_envs=1, max_steps=0, collision_system="hard", blocking="maybe",
                 fov=0, reward={"crowd_window": 4, "zeta_base": 2.0})
    message = str(info.value)
    for field in ("max_steps", "collision_system", "blocking", "fov", "reward.crowd_window",
                  "reward.zeta_base"):
        assert field in message
    assert "6 problem(s)" in message
    with pytest.raises(ValueError, match="unknown EnvConfig field"):
        make_env(num_envs=1, max_step=10)
    with pytest.raises(ValueError, match="unknown RewardConfig field"):
        make_env(num_envs=1, reward={"mvoe": -1.0})
    assert EnvConfig().validate() == EnvConfig()


def test_argument_errors():
    instances = mixed_instances(2, 3, seed=0)
    with pytest.raises(ValueError, match="num_envs=3 but 2 instances"):
        make_env(num_envs=3, instances=instances)
    with pytest.raises(ValueError, match="same number of agents"):
        make_env(instances=[instances[0], mixed_instances(1, 4, seed=0)[0]])
    with pytest.raises(ValueError, match="actions must have shape"):
        env = make_env(num_envs=2, num_agents=3, size=6)
        env.reset()
        env.world.step(np.zeros((2, 4), dtype=np.int64))


def _build_in_worker(factory) -> list:
    env = factory()
    return env.reset()["agents", "position"].tolist()


def test_factory_pickles():
    factory = functools.partial(make_env, num_envs=2, num_agents=3, size=8, seed=11)
    clone = pickle.loads(pickle.dumps(factory))
    assert clone().reset()["agents", "position"].tolist() == _build_in_worker(factory)


@pytest.mark.slow
def test_factory_in_spawned_worker():
    factory = functools.partial(make_env, num_envs=2, num_agents=3, size=8, seed=11)
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        remote = pool.apply(_build_in_worker, (factory,))
    assert remote == _build_in_worker(factory)


class GrowingMaps:
    """A curriculum-like sampler: every reset of an env draws a bigger map."""

    num_agents = 4

    def __init__(self) -> None:
        self.calls: dict[int, int] = {}

    def sample(self, env_index, rng):
        k = self.calls.get(env_index, 0)
        self.calls[env_index] = k + 1
        return random_instance(5 + 4 * k + env_index, 0.2, self.num_agents, rng)


def test_custom_sampler_with_growing_maps():
    from cramp.envs.blocking import blocking_labels_reference
    from cramp.envs.crowd import crowd_density
    from cramp.envs.observe import observe_agents, pad_world

    sampler = GrowingMaps()
    env = make_env(num_envs=2, sampler=sampler, max_steps=3, blocking_threshold=2)
    check_env_specs(env, seed=0)
    rng = np.random.default_rng(0)
    td = env.reset()
    for _ in range(3):  # each round grows the padded buffers
        td = env.reset()
        world = env.world
        for _ in range(2):
            td["agents", "action"] = torch.from_numpy(rng.integers(0, 5, size=(2, 4)))
            td = env.step(td)["next"].clone()
            for b in range(2):
                inst = world.instances[b]
                assert (world.heights[b], world.widths[b]) == inst.grid.shape
                positions = td["agents", "position"][b].numpy()
                expected = blocking_labels_reference(inst.grid, positions, inst.goals, 10, 2)
                assert td["agents", "blocking"][b, :, 0].tolist() == expected.tolist()
            # The per-episode tables, rebuilt after growing, agree with the plain scans.
            walls, occupancy = pad_world(world.obstacles, world.heights, world.widths,
                                         world.positions, 10)
            plain = observe_agents(walls, occupancy, 10, world.positions, world.goals,
                                   world.prev_action, 10, 8)
            assert np.array_equal(td["agents", "observation"].numpy(), plain["observation"])
            density = crowd_density(walls, occupancy, 10, world.positions, 5)
            assert np.allclose(td["agents", "crowd_density"][..., 0].numpy(), density)
    assert world.obstacles.shape[1] >= 5 + 4 * 3
