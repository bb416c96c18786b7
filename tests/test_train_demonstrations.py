"""Demonstration episodes (Paper III-C): plan -> actions -> exact replay in the env."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

import cramp
from cramp.envs import make_env
from cramp.experts import lacam
from cramp.experts.demonstrations import DemonstrationError, plan_to_actions
from cramp.experts.solution import Solution
from cramp.instances import random_instance
from cramp.models import ModelConfig, build_policy
from cramp.training.config import ExpertConfig, TrainEnvConfig
from cramp.training.demonstrations import (
    DEMONSTRATION,
    EXPERT_ACTION,
    with_expert_override,
)
from cramp.training.environment import make_training_env


def _lacam_paths(instance) -> np.ndarray | None:
    paths, _ = lacam.plan(instance, time_limit=2.0)
    return paths


def test_follower_waits_for_its_leader() -> None:
    # Agent 0 follows agent 1 along a row: 0 at (0,0) -> (0,1), 1 at (0,1) -> (0,2).
    paths = np.array([[[0, 0], [0, 1]], [[0, 1], [0, 2]]])
    actions = plan_to_actions(paths)[0]
    assert actions.tolist() == [[0, 4], [4, 0]]


def test_rotation_cannot_be_replayed() -> None:
    # Four agents rotating around a 2x2 block: every target is occupied at the start.
    start = np.array([[0, 0], [0, 1], [1, 1], [1, 0]])
    paths = np.stack([start, np.roll(start, -1, axis=0)])
    with pytest.raises(DemonstrationError, match="rotation"):
        plan_to_actions(paths)


def test_jump_is_rejected() -> None:
    with pytest.raises(DemonstrationError, match="jumps"):
        plan_to_actions(np.array([[[0, 0]], [[2, 0]]]))


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_replay_reproduces_the_plan(system: str) -> None:
    rng = np.random.default_rng(0)
    replayed = 0
    for _ in range(12):
        inst = random_instance(10, 0.2, 6, rng)
        paths = _lacam_paths(inst)
        assert paths is not None
        try:
            actions = plan_to_actions(paths, system)[0]
        except DemonstrationError:
            continue
        env = make_env(instances=[inst], max_steps=len(actions) + 5, collision_system=system)
        td = env.reset()
        visited = [tuple(map(tuple, td["agents", "position"][0].tolist()))]
        for step in actions:
            td["agents", "action"] = torch.as_tensor(step)[None]
            td = env.step(td)["next"]
            assert int(td["agents", "collisions"].sum()) == 0
            visited.append(tuple(map(tuple, td["agents", "position"][0].tolist())))
        # Every plan configuration is visited in order, and the replay ends on the goals.
        plan_configs = [tuple(map(tuple, p.tolist())) for p in paths]
        it = iter(visited)
        assert all(cfg in it for cfg in plan_configs)
        assert bool(td["terminated"].all())
        replayed += 1
    assert replayed >= 8


def _fake_solve(instance, planner: str, time_limit: float, **kwargs) -> Solution:
    paths, stats = lacam.plan(instance, time_limit=time_limit)
    return Solution.from_paths(
        planner, paths, np.asarray(instance.goals), success=paths is not None,
        runtime_s=stats["runtime_s"],
    )


def test_transform_marks_and_replays_demonstrations(monkeypatch: pytest.MonkeyPatch) -> None:
    if importlib.util.find_spec("cramp.planning") is None:
        # The planning API is not installed yet in this checkout: plan with LaCAM directly.
        monkeypatch.setitem(vars(cramp), "solve", _fake_solve)
    model = ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                        head_hidden=(16,))
    env_cfg = TrainEnvConfig(size=8, density=0.1, num_agents=3, max_steps=64)
    env = make_training_env(env_cfg, model, num_envs=6, seed=3,
                            expert_cfg=ExpertConfig(planner="lacam", p_demo=1.0, time_limit=2.0))
    policy = with_expert_override(build_policy(model, 3).policy)
    td = env.reset()
    assert td[DEMONSTRATION].all()
    rollout = env.rollout(64, policy, break_when_any_done=False, auto_reset=False,
                          tensordict=td)
    # Executed actions equal the expert's on demonstration steps ...
    demo = rollout[DEMONSTRATION].squeeze(-1)
    assert torch.equal(rollout["agents", "action"][demo], rollout[EXPERT_ACTION][demo])
    # ... and every demonstration finishes its episode on the goals without a collision.
    done = rollout["next", "terminated"].squeeze(-1)
    assert done.any(dim=1).all()
    first_done = done.float().argmax(dim=1)
    for b in range(6):
        steps = slice(0, int(first_done[b]) + 1)
        assert int(rollout["next", "agents", "collisions"][b, steps].sum()) == 0


def test_p_demo_zero_adds_no_keys() -> None:
    model = ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                        head_hidden=(16,))
    env = make_training_env(TrainEnvConfig(size=8, num_agents=3), model, 2, 0,
                            ExpertConfig(p_demo=0.0))
    assert DEMONSTRATION not in env.reset().keys()
