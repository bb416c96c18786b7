"""The fast acting module (`cramp.policy.fast`, `cramp.models.fast`) is the TensorDict modules'
policy, not an approximation of it: bit-identical logits and next recurrent states, identical
greedy actions and, from the same seed, identical sampled actions over whole episodes, on the
shipped checkpoint (8 observation channels) and on 4-channel networks of several shapes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictSequential

from cramp.envs import EnvConfig
from cramp.instances import random_instance
from cramp.models import ModelConfig, build_policy, policy_transforms
from cramp.models import keys as K
from cramp.models.fast import InferenceNetwork
from cramp.policy import (
    ACTION_ORDER,
    ActionDecoder,
    Execution,
    acting_policy,
    episode_env,
    load_policy,
    run_episodes,
    solve_with_policy,
)
from cramp.policy.fast import FAST_ENV, FastActingPolicy, fast_policy, rank_actions
from cramp.policy.rollout import act_on_live

NEXT_H = ("next", *K.STATE_H)
NEXT_C = ("next", *K.STATE_C)


def _network_inputs(td):
    return [td.get(key) for key in (K.OBSERVATION, K.GOAL_VECTOR, K.IS_INIT, K.STATE_H,
                                    K.STATE_C, K.NEIGHBOR_INDEX, K.NEIGHBOR_OFFSET,
                                    K.NEIGHBOR_MASK)]


def _lockstep(modules, model_cfg, env_config, instances, execution, max_steps):
    """Play the instances (one batched env) with the fast module while the TensorDict modules
    act on a copy of every state; assert both agree on every step. Returns the steps played."""
    agents = instances[0].num_agents
    env = episode_env(instances, env_config, "priority", max_steps,
                      transform=policy_transforms(model_cfg, agents))
    reference = acting_policy(modules, execution, env_config.fov)
    fast = fast_policy(acting_policy(modules, execution, env_config.fov))
    assert isinstance(fast, FastActingPolicy)
    logits_module = TensorDictSequential(modules.trunk, modules.logits_head)
    network = InferenceNetwork(modules)
    td = env.reset()
    finished = np.zeros(len(instances), dtype=bool)
    steps = 0
    with torch.no_grad():
        for _ in range(max_steps):
            live = ~finished
            index = torch.as_tensor(np.flatnonzero(live))
            expected = logits_module(td[index].clone())
            logits, next_h, next_c = network(*_network_inputs(td[index]))
            assert torch.equal(logits, expected.get(K.LOGITS))
            assert torch.equal(next_h, expected.get(NEXT_H))
            assert torch.equal(next_c, expected.get(NEXT_C))
            copy = act_on_live(reference, td.clone(), live)
            td = act_on_live(fast, td, live)
            for key in (K.ACTION, ACTION_ORDER, NEXT_H, NEXT_C):
                assert torch.equal(td.get(key), copy.get(key)), key
            td, root = env.step_and_maybe_reset(td)
            steps += 1
            finished |= td.get(("next", "done")).reshape(-1).numpy()
            if finished.all():
                break
            td = root
    env.close()
    return steps


def _build(cfg: ModelConfig, agents: int, seed: int):
    torch.manual_seed(seed)
    modules = build_policy(cfg, agents)
    modules.network.eval()
    return modules


@pytest.fixture(scope="module")
def shipped():
    return load_policy(None, 8)


@pytest.mark.parametrize("execution", [Execution(decode="greedy"), Execution(seed=3),
                                       Execution(decode="sample", temperature=0.5,
                                                 mask="walls", seed=1),
                                       Execution(mask="walls", guidance=2.0, seed=2)],
                         ids=lambda e: e.label())
def test_shipped_policy_whole_episodes_are_identical(shipped, execution) -> None:
    stored, modules = shipped
    assert stored.model.observation_channels == 8
    # Four instances in one batch: they end at different steps, so the live-env subsets run.
    rng = np.random.default_rng(5)
    instances = [random_instance(20, 0.2, 8, rng) for _ in range(4)]
    steps = _lockstep(modules, stored.model, stored.env, instances, execution, 96)
    assert steps >= 20


def test_shipped_policy_64_agents(shipped) -> None:
    stored, _ = shipped
    _, modules = load_policy(None, 64)
    instance = random_instance(32, 0.2, 64, np.random.default_rng(0))
    _lockstep(modules, stored.model, stored.env, [instance], Execution(seed=7), 24)


FOUR = EnvConfig()  # 4 observation channels (heuristic_channels off)


@pytest.mark.parametrize(
    "cfg",
    [
        ModelConfig(),  # the default preset, 4 channels
        ModelConfig(use_gnn=False),
        ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, lstm_layers=2,
                    gnn_dims=(8, 12), gnn_hops=3, head_hidden=(16, 12)),
        ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                    gnn_hops=1, head_hidden=()),
    ],
    ids=["default", "no_gnn", "deep", "no_fc"],
)
@pytest.mark.parametrize("decode", ["greedy", "sample"])
def test_four_channel_networks_whole_episodes_are_identical(cfg, decode) -> None:
    assert cfg.observation_channels == 4
    modules = _build(cfg, 6, seed=11)
    rng = np.random.default_rng(2)
    instances = [random_instance(12, 0.2, 6, rng) for _ in range(3)]
    _lockstep(modules, cfg, FOUR, instances, Execution(decode=decode, mask="none", seed=4), 64)


def test_single_agent_envs_and_single_frame_batches() -> None:
    # One frame per batch (one env of one agent, or the last live one) takes PyTorch's own
    # conv kernel, not oneDNN; the fast module must follow that choice.
    stored, modules = load_policy(None, 1)
    rng = np.random.default_rng(4)
    instances = [random_instance(12, 0.1, 1, rng) for _ in range(4)]
    steps = _lockstep(modules, stored.model, stored.env, instances, Execution(seed=2), 40)
    assert steps < 40  # all ended: the batch shrank to one frame on the way
    cfg = ModelConfig()
    _lockstep(_build(cfg, 1, seed=5), cfg, FOUR, instances[:1], Execution(decode="greedy"), 20)


def test_the_fast_module_follows_weight_changes() -> None:
    cfg = ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                      head_hidden=(16,))
    modules = _build(cfg, 4, seed=0)
    network = InferenceNetwork(modules)
    env = episode_env([random_instance(10, 0.2, 4, np.random.default_rng(0))], FOUR,
                      "priority", 8, transform=policy_transforms(cfg, 4))
    td = env.reset()
    logits_module = TensorDictSequential(modules.trunk, modules.logits_head)
    with torch.no_grad():
        before, _, _ = network(*_network_inputs(td))
        other = _build(cfg, 4, seed=1)
        modules.network.load_state_dict(other.network.state_dict())
        after, _, _ = network(*_network_inputs(td))
        expected = logits_module(td.clone()).get(K.LOGITS)
    assert not torch.equal(before, after)
    assert torch.equal(after, expected)


def test_rank_actions_is_the_decoders_ranking() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(256, 6, 5, generator=g)
    logits[:64] = torch.round(logits[:64])  # ties
    logits[64:72, :, 2] = float("nan")
    logits[72:80, :, 1] = float("inf")
    logits[80:88, :, 3] = float("-inf")
    logits[88:96] = 0.0
    logits[96:100, :, 0] = -0.0
    mask = torch.rand(256, 6, 5, generator=g) > 0.4
    observation = torch.zeros(256, 6, 4, 10, 10, dtype=torch.uint8)
    for execution in (Execution(decode="greedy"), Execution(decode="greedy", mask="none")):
        decoder = ActionDecoder(execution, fov=10)
        _, order = decoder(logits, mask, observation)
        allowed = decoder.allowed(mask, observation)
        assert torch.equal(rank_actions(decoder.score(logits), allowed), order)


def test_fast_path_is_used_and_can_be_turned_off(shipped, monkeypatch) -> None:
    stored, modules = shipped
    policy = acting_policy(modules, Execution(), stored.env.fov)
    assert isinstance(fast_policy(policy), FastActingPolicy)
    assert fast_policy(modules.greedy_policy) is modules.greedy_policy
    monkeypatch.setenv(FAST_ENV, "0")
    assert fast_policy(policy) is policy


@pytest.mark.parametrize("options", [{"decode": "greedy"}, {"seed": 5},
                                     {"shield": "pibt", "seed": 2},
                                     {"collision_system": "soft", "temperature": 0.7}])
def test_solve_with_policy_paths_do_not_depend_on_the_path(options, monkeypatch) -> None:
    instance = random_instance(20, 0.2, 8, np.random.default_rng(2))
    fast = solve_with_policy(instance, max_steps=128, **options)
    monkeypatch.setenv(FAST_ENV, "0")
    slow = solve_with_policy(instance, max_steps=128, **options)
    np.testing.assert_array_equal(fast.paths, slow.paths)
    assert fast.info == {**slow.info, "checkpoint": fast.info["checkpoint"]}


def test_run_episodes_results_match_for_an_evaluation_batch(tiny_policy_checkpoint: Path,
                                                             monkeypatch) -> None:
    stored, modules = load_policy(tiny_policy_checkpoint, 4)
    rng = np.random.default_rng(9)
    instances = [random_instance(10, 0.1, 4, rng) for _ in range(5)]

    def play():
        env = episode_env(instances, stored.env, "priority", 30,
                          transform=policy_transforms(stored.model, 4))
        return run_episodes(env, acting_policy(modules, Execution(seed=1), stored.env.fov), 30)

    fast = play()
    monkeypatch.setenv(FAST_ENV, "0")
    slow = play()
    for field in dataclasses.fields(fast):
        np.testing.assert_array_equal(getattr(fast, field.name), getattr(slow, field.name))


def test_without_a_primer_the_state_starts_from_zeros_as_in_the_modules() -> None:
    from torchrl.envs import InitTracker, TransformedEnv

    from cramp.envs import make_env

    cfg = ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                      head_hidden=(16,))
    modules = _build(cfg, 4, seed=3)
    instance = random_instance(10, 0.2, 4, np.random.default_rng(1))
    env = TransformedEnv(make_env(instances=[instance], blocking="off"), InitTracker())
    td = env.reset()
    reference = acting_policy(modules, Execution(decode="greedy"), 10)
    fast = fast_policy(acting_policy(modules, Execution(decode="greedy"), 10))
    with torch.no_grad():
        expected = reference(td.clone())
        got = fast(td.clone())
    for key in (K.ACTION, ACTION_ORDER, NEXT_H, NEXT_C):
        assert torch.equal(got.get(key), expected.get(key)), key
    with pytest.raises(KeyError, match="InitTracker"):
        fast(make_env(instances=[instance], blocking="off").reset())
