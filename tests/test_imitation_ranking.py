"""The ranking imitation target (cost-to-go of every action) and DAgger rounds played the way
the policy is executed (sampled decoding, the CS-PIBT shield)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from cramp.distances import bfs_distance_maps
from cramp.envs import make_env
from cramp.instances import random_instance
from cramp.models import ModelConfig, build_policy
from cramp.objectives import LossConfig
from cramp.objectives.imitation import RANKING_TEMPERATURE, ImitationLoss, cost_to_go_ranking
from cramp.objectives.loss import EXPERT_ACTION
from cramp.policy import MASKS
from cramp.training import pretrain as P
from cramp.training import pretrain_dagger
from cramp.training.config import ConfigError, TrainEnvConfig, build_config
from cramp.training.pretrain_config import DAGGER_MASKS

DELTAS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))
TINY8 = ModelConfig(conv_channels=(8, 16), goal_embedding=4, feature_dim=32, lstm_hidden=32,
                    gnn_dims=(16,), gnn_hops=1, head_hidden=(32,), observation_channels=8)


def _reference_ranking(grid: np.ndarray, position, goal) -> np.ndarray:
    """softmax(-(d(next) - d(here)) / T) over the free moves, by BFS from the goal."""
    dist = bfs_distance_maps(grid, np.asarray([goal]))[0]
    here = dist[position[0], position[1]]
    scores = np.full(5, -np.inf)
    for a, (dr, dc) in enumerate(DELTAS):
        r, c = position[0] + dr, position[1] + dc
        if 0 <= r < grid.shape[0] and 0 <= c < grid.shape[1] and not grid[r, c]:
            scores[a] = -(float(dist[r, c]) - float(here)) / RANKING_TEMPERATURE
    weights = np.exp(scores - scores.max())
    return weights / weights.sum()


@pytest.mark.parametrize("seed", range(6))
def test_ranking_matches_a_bfs_reference(seed):
    instances = [random_instance(12, 0.25, 6, np.random.default_rng(seed))]
    env = make_env(instances=instances, heuristic_channels=True)
    td = env.reset()
    ranking = cost_to_go_ranking(td.get(("agents", "observation")))[0]
    inst = instances[0]
    for agent in range(6):
        want = _reference_ranking(np.asarray(inst.grid), tuple(inst.starts[agent]),
                                  tuple(inst.goals[agent]))
        np.testing.assert_allclose(ranking[agent].numpy(), want, rtol=1e-5, atol=1e-7)


def test_ranking_worked_example():
    """An agent two cells left of its goal in an open corridor: right first, stay next,
    the other free moves last, the walls never."""
    grid = np.ones((3, 5), dtype=bool)
    grid[1, :] = False
    grid[0, 1] = False  # one free cell above the agent
    from cramp.instances import Instance
    env = make_env(instances=[Instance(grid, np.array([[1, 1]]), np.array([[1, 3]]))],
                   heuristic_channels=True)
    ranking = cost_to_go_ranking(env.reset().get(("agents", "observation")))[0, 0]
    e2, e_2 = np.exp(2.0), np.exp(-2.0)
    total = e2 + 1.0 + 2 * e_2  # right; stay; up and left lead further away; down is a wall
    want = np.array([1.0, e_2, 0.0, e_2, e2]) / total
    np.testing.assert_allclose(ranking.numpy(), want, rtol=1e-6)


def test_ranking_needs_the_cost_to_go_channels():
    with pytest.raises(ValueError, match="heuristic_channels"):
        cost_to_go_ranking(torch.zeros(2, 4, 10, 10, dtype=torch.uint8))


def test_ranking_share_is_validated():
    with pytest.raises(ValueError, match="imitation_ranking"):
        LossConfig(imitation_ranking=1.0).validate()
    with pytest.raises(ValueError, match="imitation_ranking"):
        LossConfig(imitation_ranking=-0.1).validate()


def test_a_run_with_ranking_but_no_cost_to_go_channels_is_refused_at_start():
    with pytest.raises(ConfigError, match="imitation_ranking=0.05 needs env.heuristic_channels"):
        build_config({"loss": {"imitation_ranking": 0.05}})
    cfg = build_config({"loss": {"imitation_ranking": 0.05}, "env": {"heuristic_channels": True},
                        "model": {"observation_channels": 8}})
    assert cfg.loss.imitation_ranking == 0.05


def _corrections_batch(modules, env_cfg):
    return P.collect_corrections(modules.greedy_policy, env_cfg, TINY8, 2, seed=1,
                                 planner="lacam", time_limit=1.0, inflation=2.0)


def test_ranking_target_changes_the_loss_and_keeps_share_zero_exact():
    torch.manual_seed(0)
    env_cfg = TrainEnvConfig(size=8, density=0.1, num_agents=3, max_steps=6,
                             heuristic_channels=True)
    modules = build_policy(TINY8, env_cfg.num_agents)
    batch = _corrections_batch(modules, env_cfg)
    plain = ImitationLoss(modules, LossConfig(critic_coeff=0.0), masked_greedy=True)(batch)
    ranked = ImitationLoss(modules, LossConfig(critic_coeff=0.0, imitation_ranking=0.3),
                           masked_greedy=True)(batch)
    # Same network, same batch: only the imitation target differs.
    assert float(plain["loss_valid"]) == pytest.approx(float(ranked["loss_valid"]))
    assert float(plain["accuracy"]) == pytest.approx(float(ranked["accuracy"]))
    assert abs(float(plain["loss_imitation"]) - float(ranked["loss_imitation"])) > 1e-4
    # Share 0 is exactly the one-hot cross-entropy.
    logits_loss = ImitationLoss(modules, LossConfig(critic_coeff=0.0, imitation_ranking=0.0),
                                masked_greedy=True)(batch)
    assert float(logits_loss["loss_imitation"]) == float(plain["loss_imitation"])


def test_dagger_actor_follows_the_execution():
    modules = build_policy(TINY8, 3)
    cfg = build_config({"model": dataclasses.asdict(TINY8), "env": {"heuristic_channels": True}})
    assert P.dagger_actor(modules, cfg.pretrain, TINY8, 10, 0) is modules.greedy_policy
    sampled = dataclasses.replace(cfg.pretrain, dagger_decode="sample", dagger_temperature=0.5)
    actor = P.dagger_actor(modules, sampled, TINY8, 10, 7)
    decoder = actor.module[-1].module
    assert decoder.execution.decode == "sample" and decoder.execution.temperature == 0.5
    assert decoder.execution.seed == 7 and decoder.execution.shield == "none"


def test_shielded_sampled_rounds_step_with_the_shields_actions(monkeypatch):
    """A round through the shield steps the env with the shield's joint action (CS-PIBT over
    the sampled ranking), every step, and the expert labels the states reached."""
    # A crowded map: sampled choices of an untrained policy contest cells every few steps.
    env_cfg = TrainEnvConfig(size=6, density=0.0, num_agents=10, max_steps=10,
                             heuristic_channels=True)
    modules = build_policy(TINY8, env_cfg.num_agents)
    cfg = build_config({"model": dataclasses.asdict(TINY8), "env": {"heuristic_channels": True},
                        "pretrain": {"dagger_decode": "sample", "dagger_shield": True}})
    actor = P.dagger_actor(modules, cfg.pretrain, TINY8, 10, 3)
    shielded, decoded = [], []
    original = P._shield_actions

    def record(guard, td, live, first):
        decoded.append(td.get(("agents", "action")).clone())
        original(guard, td, live, first)
        shielded.append(td.get(("agents", "action")).clone())

    # collect_corrections looks the shield step up in its own module.
    monkeypatch.setattr(pretrain_dagger, "_shield_actions", record)
    trace: dict = {}
    batch = P.collect_corrections(actor, env_cfg, TINY8, 3, seed=2, planner="lacam",
                                  time_limit=1.0, inflation=2.0, shield=True, trace=trace)
    assert len(shielded) == batch.batch_size[1]
    # The shield answers with moves from each agent's ranking; an untrained policy's sampled
    # choices collide, and the shield changes some of them.
    assert any(not torch.equal(a, b) for a, b in zip(decoded, shielded, strict=True))
    positions = trace["positions"]  # [E, T, A, 2]
    for e in range(positions.shape[0]):
        for t in range(positions.shape[1]):
            cells = {tuple(p) for p in positions[e, t]}
            assert len(cells) == env_cfg.num_agents
    labels = batch.get(EXPERT_ACTION)
    assert ((labels >= 0) & (labels < 5)).all()
    # LaCAM may not answer every crowded state within its limit; most are labelled.
    assert int(batch.get("step_valid").sum()) >= batch.batch_size[1]


def test_dagger_settings_are_validated():
    problems = dataclasses.replace(
        build_config({}).pretrain, dagger_decode="beam", dagger_temperature=0.0,
        dagger_shield="yes").problems()
    text = "\n".join(problems)
    assert "dagger_decode" in text and "dagger_temperature" in text and "dagger_shield" in text


def test_dagger_rounds_can_act_as_the_guided_swap_shield(monkeypatch):
    modules = build_policy(TINY8, 3)
    cfg = build_config({"model": dataclasses.asdict(TINY8), "env": {"heuristic_channels": True},
                        "pretrain": {"dagger_decode": "sample", "dagger_shield": True,
                                     "dagger_swap": True, "dagger_mask": "walls",
                                     "dagger_guidance": 3.0}})
    execution = P.dagger_actor(modules, cfg.pretrain, TINY8, 10, 5).module[-1].module.execution
    assert (execution.shield, execution.mask, execution.guidance) == ("pibt_swap", "walls", 3.0)
    # A mask or guidance alone also leaves the plain greedy module.
    masked = dataclasses.replace(cfg.pretrain, dagger_decode="greedy", dagger_shield=False,
                                 dagger_swap=False, dagger_guidance=0.0)
    execution = P.dagger_actor(modules, masked, TINY8, 10, 5).module[-1].module.execution
    assert (execution.decode, execution.mask, execution.shield) == ("greedy", "walls", "none")
    # The round builds its shield with the swap technique.
    swaps = []
    original = pretrain_dagger.shield_for
    monkeypatch.setattr(pretrain_dagger, "shield_for",
                        lambda env, swap=False: swaps.append(swap) or original(env, swap=swap))
    env_cfg = TrainEnvConfig(size=6, density=0.0, num_agents=3, max_steps=3,
                             heuristic_channels=True)
    actor = P.dagger_actor(modules, cfg.pretrain, TINY8, 10, 5)
    P.collect_corrections(actor, env_cfg, TINY8, 2, seed=1, planner="lacam", time_limit=1.0,
                          inflation=2.0, shield=True, swap=True)
    assert swaps == [True]


def test_dagger_execution_settings_are_validated():
    assert DAGGER_MASKS == MASKS
    problems = dataclasses.replace(
        build_config({}).pretrain, dagger_mask="edges", dagger_guidance=-1.0,
        dagger_swap=True, dagger_temperature=float("inf")).problems()
    text = "\n".join(problems)
    assert "dagger_mask" in text and "dagger_guidance" in text and "dagger_swap=true needs" in text
    assert "dagger_temperature must be a finite number" in text
    with pytest.raises(ConfigError, match="dagger_guidance"):
        build_config({"pretrain": {"dagger_guidance": 2.0}})
