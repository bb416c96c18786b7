"""cramp.experts.demonstration: expert plans replayed in the env reproduce the plan exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import cramp
from cramp.envs import make_env
from cramp.envs.rules import COLLISION_SYSTEMS, OUTCOME_MOVED, OUTCOME_STAY, resolve_moves
from cramp.experts.demonstrations import DemonstrationError, demonstration, plan_to_actions
from cramp.instances import Instance, random_instance


def replay_with_rules(instance: Instance, actions: np.ndarray, system: str) -> np.ndarray:
    """Positions after each joint action, through the env's collision kernel."""
    grid = instance.grid[None]
    hw = np.array([instance.height]), np.array([instance.width])
    positions = instance.starts[None].astype(np.int64).copy()
    visited = [positions[0].copy()]
    for joint in actions:
        positions, outcome = resolve_moves(
            positions, joint[None].astype(np.int64), grid, *hw, COLLISION_SYSTEMS[system]
        )
        # A demonstration never collides: every issued move succeeds.
        assert np.all((outcome == OUTCOME_MOVED) | (outcome == OUTCOME_STAY))
        visited.append(positions[0].copy())
    return np.stack(visited)


def plan_configurations_in_order(paths: np.ndarray, visited: np.ndarray) -> bool:
    """Every plan configuration appears in the replay, in order, ending at the last one."""
    t = 0
    for config in visited:
        if t < len(paths) and np.array_equal(config, paths[t]):
            t += 1
        while t < len(paths) and t > 0 and np.array_equal(paths[t], paths[t - 1]):
            t += 1  # plan steps where nobody moves produce no env step
    return t == len(paths) and np.array_equal(visited[-1], paths[-1])


def corridor_train() -> Instance:
    # Agent 0 follows agent 1 along a corridor: under priority, 0 acts first and must wait.
    grid = np.ones((3, 6), dtype=bool)
    grid[1, :] = False
    return Instance(grid, starts=[(1, 0), (1, 1)], goals=[(1, 4), (1, 5)])


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_follower_with_lower_index(system):
    inst = corridor_train()
    paths = np.array([[[1, 0], [1, 1]], [[1, 1], [1, 2]], [[1, 2], [1, 3]],
                      [[1, 3], [1, 4]], [[1, 4], [1, 5]]])
    actions, positions, plan_step = plan_to_actions(paths, system)
    if system == "soft":
        assert actions.shape == (4, 2)  # verbatim: one env step per plan step
        assert np.array_equal(positions, paths)
    else:
        # Each plan step takes two sub-steps: the leader (index 1) first, then the follower.
        assert actions.shape == (8, 2)
        assert actions[0].tolist() == [0, 4] and actions[1].tolist() == [4, 0]
        assert plan_step.tolist() == [1, 1, 2, 2, 3, 3, 4, 4]
    visited = replay_with_rules(inst, actions, system)
    assert np.array_equal(visited, positions)
    assert plan_configurations_in_order(paths, visited)


def test_follower_with_higher_index_moves_in_one_step_under_priority():
    # Leader 0 acts first and frees the cell for follower 1 in the same env step.
    paths = np.array([[[1, 1], [1, 0]], [[1, 2], [1, 1]]])
    actions, _, _ = plan_to_actions(paths, "priority")
    assert actions.tolist() == [[4, 4]]


def test_rotation_refused_under_priority_and_replayed_under_soft():
    grid = np.zeros((2, 2), dtype=bool)
    ring = [(0, 0), (0, 1), (1, 1), (1, 0)]
    inst = Instance(grid, starts=ring, goals=ring[1:] + ring[:1])
    paths = np.array([ring, ring[1:] + ring[:1]])
    with pytest.raises(DemonstrationError) as info:
        plan_to_actions(paths, "priority")
    assert info.value.reason == "rotation"
    actions, positions, _ = plan_to_actions(paths, "soft")
    assert np.array_equal(replay_with_rules(inst, actions, "soft"), positions)


def test_bad_arguments():
    with pytest.raises(ValueError, match="collision_system"):
        plan_to_actions(np.zeros((1, 1, 2)), "hard")
    with pytest.raises(ValueError, match="paths"):
        plan_to_actions(np.zeros((3, 2)), "soft")
    with pytest.raises(DemonstrationError, match="jumps"):
        plan_to_actions(np.array([[[0, 0]], [[0, 2]]]), "soft")
    inst = corridor_train()
    with pytest.raises(ValueError, match="collision_system"):
        demonstration(inst, collision_system="hard")


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    size=st.integers(6, 12),
    density=st.sampled_from([0.0, 0.1, 0.2, 0.3]),
    agents=st.integers(2, 8),
    planner=st.sampled_from(["odrmstar", "lacam"]),
    system=st.sampled_from(["priority", "soft"]),
)
def test_replay_reproduces_plans_on_random_instances(seed, size, density, agents, planner, system):
    try:
        inst = random_instance(size, density, agents, np.random.default_rng(seed))
    except ValueError:
        return  # the map cannot hold the agents
    demo = demonstration(inst, planner=planner, collision_system=system, time_limit=2.0)
    if not demo.ok:
        assert demo.reason in {"timeout", "no_solution", "rotation"}
        assert demo.num_steps == 0
        return
    visited = replay_with_rules(inst, demo.actions, system)
    assert np.array_equal(visited, demo.positions)
    assert plan_configurations_in_order(demo.solution.paths, visited)
    assert np.array_equal(visited[-1], inst.goals)


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_replay_through_make_env_reaches_goals(system):
    rng = np.random.default_rng(3)
    instances = [random_instance(10, 0.2, 6, rng) for _ in range(4)]
    pairs = [(i, demonstration(i, planner="lacam", collision_system=system)) for i in instances]
    pairs = [(i, d) for i, d in pairs if d.ok]
    assert pairs, "LaCAM should solve these small instances"
    demos = [d for _, d in pairs]
    env = make_env(instances=[i for i, _ in pairs], max_steps=256, collision_system=system)
    td = env.reset()
    horizon = max(d.num_steps for d in demos)
    for s in range(horizon):
        joint = np.zeros((len(demos), instances[0].num_agents), dtype=np.int64)
        for b, d in enumerate(demos):
            if s < d.num_steps:
                joint[b] = d.actions[s]
        td["agents", "action"] = torch.from_numpy(joint)
        td = env.step(td)["next"]
        position = td["agents", "position"].numpy()
        for b, d in enumerate(demos):
            step = min(s + 1, d.num_steps)
            assert np.array_equal(position[b], d.positions[step])
        assert int(td["agents", "collisions"].sum()) == 0
    assert bool(td["terminated"].all())


def test_expert_failure_is_a_normal_result():
    # Two agents that must swap in a dead-end corridor: no solution exists.
    grid = np.ones((3, 5), dtype=bool)
    grid[1, :] = False
    inst = Instance(grid, starts=[(1, 0), (1, 1)], goals=[(1, 1), (1, 0)])
    demo = cramp.experts.demonstration(inst, planner="lacam", time_limit=1.0)
    assert not demo.ok and demo.reason == "no_solution"
    assert demo.actions.shape == (0, 2)
