"""Offline imitation pretraining: demonstration sets, replay, behaviour cloning, DAgger labels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from cramp.models import ModelConfig, build_policy
from cramp.objectives import LossConfig
from cramp.objectives.imitation import RETURN, STEP_VALID, ImitationLoss
from cramp.objectives.loss import EXPERT_ACTION
from cramp.training import pretrain as P
from cramp.training.config import ConfigError, TrainEnvConfig, build_config

TINY = ModelConfig(conv_channels=(8, 16), goal_embedding=4, feature_dim=32, lstm_hidden=32,
                   gnn_dims=(16,), gnn_hops=1, head_hidden=(32,))
ENV = TrainEnvConfig(size=8, density=0.1, num_agents=3, max_steps=32)


@pytest.fixture(scope="module")
def demos() -> P.DemonstrationSet:
    return P.generate_demonstrations(ENV, 6, "lacam", seed=3, time_limit=2.0)


def test_generation_is_seeded_and_padded(demos):
    again = P.generate_demonstrations(ENV, 6, "lacam", seed=3, time_limit=2.0)
    assert np.array_equal(demos.actions, again.actions)
    assert np.array_equal(demos.starts, again.starts)
    assert demos.actions.shape == (6, int(demos.lengths.max()), 3)
    assert (demos.lengths > 0).all()
    for e, length in enumerate(demos.lengths):
        assert not demos.actions[e, length:].any()  # padding is "stay"
    other = P.generate_demonstrations(ENV, 6, "lacam", seed=4, time_limit=2.0)
    assert not np.array_equal(other.starts, demos.starts)


def test_cache_round_trip_and_mismatch(demos, tmp_path):
    path = tmp_path / "d.npz"
    P.save_demonstrations(demos, path)
    loaded = P.load_demonstrations(path)
    assert np.array_equal(loaded.actions, demos.actions)
    assert loaded.meta == demos.meta
    subset, source = P.obtain_demonstrations(ENV, 4, "lacam", 3, 2.0, 2.0, path)
    assert source == "cache" and len(subset) == 4
    assert np.array_equal(subset.lengths, demos.lengths[:4])
    with pytest.raises(ValueError, match="seed"):
        P.obtain_demonstrations(ENV, 4, "lacam", 99, 2.0, 2.0, path)


def test_replay_matches_the_recorded_actions(demos):
    batches = P.replay_demonstrations(demos, ENV, TINY, batch_episodes=4, gamma=0.95)
    assert sum(b.batch_size[0] for b in batches) == len(demos)
    total_valid = sum(int(b.get(STEP_VALID).sum()) for b in batches)
    assert total_valid == int(demos.lengths.sum())
    recorded = {tuple(a[:n].ravel().tolist()) for a, n in zip(demos.actions, demos.lengths,
                                                              strict=True)}
    for batch in batches:
        valid = batch.get(STEP_VALID).squeeze(-1)
        assert bool(batch.get("is_init")[:, 0].all())  # every sequence starts an episode
        for e in range(batch.batch_size[0]):
            n = int(valid[e].sum())
            assert tuple(batch.get(EXPERT_ACTION)[e, :n].ravel().tolist()) in recorded
        returns = batch.get(RETURN)
        assert torch.isfinite(returns).all()
        assert (returns[~valid] == 0).all()


def test_behaviour_cloning_fits_a_small_set(demos):
    torch.manual_seed(0)
    batches = P.replay_demonstrations(demos, ENV, TINY, batch_episodes=6, gamma=0.95)
    modules = build_policy(TINY, ENV.num_agents)
    loss = ImitationLoss(modules, LossConfig(critic_coeff=0.0), masked_greedy=True)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)
    rows: list[dict] = []
    P.behaviour_cloning(loss, optimizer, batches, TINY, 60, 10.0, None, lambda: False,
                        rows.append, seed=0)
    assert rows[-1]["loss_imitation"] < 0.7 * rows[0]["loss_imitation"]
    assert rows[-1]["accuracy"] > rows[0]["accuracy"]


def test_behaviour_cloning_stops_when_asked(demos):
    batches = P.replay_demonstrations(demos, ENV, TINY, batch_episodes=2, gamma=0.95)
    modules = build_policy(TINY, ENV.num_agents)
    loss = ImitationLoss(modules, LossConfig(), masked_greedy=True)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)
    done = P.behaviour_cloning(loss, optimizer, batches, TINY, 5, 10.0, None, lambda: True,
                               lambda row: None, seed=0)
    assert done["updates"] == 0


def test_corrections_label_the_policy_states():
    modules = build_policy(TINY, ENV.num_agents)
    env_cfg = dataclasses.replace(ENV, max_steps=6)
    batch = P.collect_corrections(modules.greedy_policy, env_cfg, TINY, 3, seed=1,
                                  planner="lacam", time_limit=1.0, inflation=2.0)
    assert batch.batch_size[0] == 3 and batch.batch_size[1] <= 6
    labels = batch.get(EXPERT_ACTION)
    assert labels.shape == (*batch.batch_size, ENV.num_agents)
    assert ((labels >= 0) & (labels < 5)).all()
    assert bool(batch.get(STEP_VALID)[:, 0].all())
    # An untrained policy rarely finishes in 6 steps, so most steps are labelled ones.
    assert int(batch.get(STEP_VALID).sum()) >= 3


def test_pretrain_config_reports_every_problem():
    with pytest.raises(ConfigError) as err:
        build_config({"pretrain": {"episodes": -1, "lr": 0, "planner": "astar",
                                   "batch_episodes": 0}})
    text = str(err.value)
    for key in ("pretrain.episodes", "pretrain.lr", "pretrain.planner", "pretrain.batch_episodes"):
        assert key in text


def test_split_by_length_trims_padding():
    from tensordict import TensorDict

    valid = torch.zeros(4, 10, 1, dtype=torch.bool)
    for e, n in enumerate((10, 2, 7, 3)):
        valid[e, :n] = True
    batch = TensorDict({STEP_VALID: valid, "x": torch.arange(40).reshape(4, 10)},
                       batch_size=[4, 10])
    parts = P._split_by_length(batch, 2)
    assert [tuple(p.batch_size) for p in parts] == [(2, 3), (2, 10)]
    assert sum(int(p.get(STEP_VALID).sum()) for p in parts) == 22
    assert parts[0].get("x")[:, 0].tolist() == [10, 30]  # episodes 1 and 3, the short ones
