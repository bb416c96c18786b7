"""Greedy episodes (`cramp.policy.rollout`): one result per env, and the network is run only
on envs still in their first episode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import TransformedEnv

from cramp.envs import make_env
from cramp.evaluation.policies import goal_greedy_policy
from cramp.instances import Instance
from cramp.models import ModelConfig, build_policy, policy_transforms
from cramp.policy.rollout import act, act_on_live, greedy_episodes


def _instances() -> list[Instance]:
    # Two agents in separate rows of an empty 8x8 map, goals 1, 3 and 6 steps to the right.
    grid = np.zeros((8, 8), dtype=bool)
    return [Instance(grid, [(0, 0), (4, 0)], [(0, d), (4, d)]) for d in (1, 3, 6)]


class _GreedyModule(TensorDictModuleBase):
    """goal_greedy_policy as a TensorDict module, recording the batch sizes it is called with."""

    in_keys = [("agents", "position"), ("agents", "goal"), ("agents", "action_mask")]
    out_keys = [("agents", "action")]

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[int] = []

    def forward(self, td):
        self.seen.append(td.batch_size[0])
        td.set(("agents", "action"), goal_greedy_policy(td))
        return td


def test_finished_envs_drop_out_of_the_policy_batch() -> None:
    module = _GreedyModule()
    env = make_env(instances=_instances(), max_steps=10, blocking="off")
    result = greedy_episodes(env, module, 10)
    seen = module.seen
    assert result.success.tolist() == [True, True, True]
    assert result.steps.tolist() == [1, 3, 6]
    assert seen == [3, 2, 2, 1, 1, 1]
    assert result.paths.shape == (7, 3, 2, 2)
    # A finished env's rows repeat its final positions.
    assert result.paths[-1, 0].tolist() == [[0, 1], [4, 1]]


def test_plain_callables_always_get_the_whole_batch() -> None:
    seen = []

    def greedy(td):
        seen.append(td.batch_size[0])
        return goal_greedy_policy(td)

    env = make_env(instances=_instances(), max_steps=10, blocking="off")
    result = greedy_episodes(env, greedy, 10)
    assert result.steps.tolist() == [1, 3, 6]
    assert seen == [3] * 6


def test_act_on_live_matches_the_full_batch_on_the_live_envs() -> None:
    cfg = ModelConfig(conv_channels=(8, 16), goal_embedding=4, feature_dim=32, lstm_hidden=32,
                      gnn_dims=(16,), gnn_hops=1, head_hidden=(32,))
    modules = build_policy(cfg, 2)
    env = TransformedEnv(make_env(instances=_instances(), max_steps=10, blocking="off"),
                         policy_transforms(cfg, 2))
    td = env.reset()
    full = act(modules.greedy_policy, td.clone())
    live = np.array([True, False, True])
    part = act_on_live(modules.greedy_policy, td.clone(), live)
    for key in full.keys(include_nested=True, leaves_only=True):
        assert torch.equal(part.get(key)[[0, 2]], full.get(key)[[0, 2]]), key
    assert part.get(("agents", "action"))[1].eq(0).all()


def test_a_policy_that_breaks_the_contract_gets_a_clear_error() -> None:
    env = make_env(instances=_instances(), max_steps=4, blocking="off")

    def returns_a_list(td):
        return [[0, 0]] * 3

    with pytest.raises(TypeError, match=r"int64\[B, A\] actions .* got list"):
        greedy_episodes(env, returns_a_list, 4)

    class WritesNothing(TensorDictModuleBase):
        in_keys = [("agents", "position")]
        out_keys = [("agents", "action")]

        def forward(self, td):
            return td

    with pytest.raises(TypeError, match=r"must write \('agents', 'action'\)"):
        greedy_episodes(env, WritesNothing(), 4)
