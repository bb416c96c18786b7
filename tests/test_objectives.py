"""Tests for cramp.objectives: value estimators and the CRAMP multi-loss on hand-made batches."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.modules import set_recurrent_mode

from cramp.models import build_policy
from cramp.models import keys as K
from cramp.objectives import (
    ADVANTAGE,
    DEMONSTRATION,
    EXPERT_ACTION,
    LOSS_TERMS,
    VALUE_TARGET,
    CrampLoss,
    LossConfig,
    compute_advantage,
    loss_preset,
    make_value_estimator,
)
from test_models import TINY, make_fake_env

ENVS, AGENTS, STEPS = 3, 4, 9


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    modules = build_policy(TINY, AGENTS)
    # The collection policy also stores step-mode values, to check the estimator against them.
    recorder = TensorDictSequential(
        modules.trunk,
        modules.actor,
        modules.value_head,
        selected_out_keys=[
            K.ACTION,
            K.ACTION_LOG_PROB,
            K.STATE_VALUE,
            ("next", *K.STATE_H),
            ("next", *K.STATE_C),
        ],
    )
    with torch.no_grad():
        rollout = make_fake_env(TINY, ENVS, AGENTS).rollout(
            STEPS, recorder, break_when_any_done=False
        )
    rollout["agents", "blocking"] = (torch.rand(ENVS, STEPS, AGENTS, 1) < 0.3).float()
    return modules, rollout


def with_advantage(modules, rollout, cfg=None):
    cfg = cfg or LossConfig()
    return compute_advantage(make_value_estimator(cfg, modules.critic), rollout)


def test_presets_and_validation():
    primal = loss_preset("primal")
    assert (
        primal.critic_coeff,
        primal.valid_coeff,
        primal.entropy_coeff,
        primal.blocking_coeff,
    ) == (0.5, 0.5, 0.01, 0.5)
    assert loss_preset("cramp").gamma == 0.95
    with pytest.raises(ValueError) as err:
        LossConfig(critic_coeff=-1, value_estimator="mc", gamma=1.5).validate()
    for field in ("critic_coeff", "value_estimator", "gamma"):
        assert f"loss.{field}" in str(err.value)


def test_estimator_values_equal_step_mode_values(setup):
    modules, rollout = setup
    batch = with_advantage(modules, rollout, LossConfig(value_estimator="gae", lmbda=0.9))
    # Recurrent-mode values equal those computed step by step during collection ...
    torch.testing.assert_close(batch[K.STATE_VALUE], rollout[K.STATE_VALUE], rtol=0, atol=1e-5)
    next_value = batch[("next", *K.STATE_VALUE)]
    done = rollout["next", "done"].squeeze(-1)
    # ... and next-values equal the following step's value inside an episode.
    inside = ~done[:, :-1]
    torch.testing.assert_close(
        next_value[:, :-1][inside], rollout[K.STATE_VALUE][:, 1:][inside], rtol=0, atol=1e-5
    )


@pytest.mark.parametrize("estimator,lmbda", [("gae", 0.9), ("nstep", 1.0)])
def test_advantage_matches_hand_recursion(setup, estimator, lmbda):
    modules, rollout = setup
    gamma = 0.95
    batch = with_advantage(modules, rollout, LossConfig(value_estimator=estimator, lmbda=0.9))
    value = batch[K.STATE_VALUE].squeeze(-1)
    next_value = batch[("next", *K.STATE_VALUE)].squeeze(-1)
    reward = rollout["next", "agents", "reward"].squeeze(-1)
    term = rollout["next", "agents", "terminated"].squeeze(-1).float()
    done = rollout["next", "agents", "done"].squeeze(-1).float()
    expected = torch.zeros_like(value)
    running = torch.zeros_like(value[:, 0])
    for t in reversed(range(STEPS)):
        delta = reward[:, t] + gamma * (1 - term[:, t]) * next_value[:, t] - value[:, t]
        running = delta + gamma * lmbda * (1 - done[:, t]) * running
        expected[:, t] = running
    torch.testing.assert_close(batch[ADVANTAGE].squeeze(-1), expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(
        batch[VALUE_TARGET].squeeze(-1), expected + value, rtol=1e-5, atol=1e-5
    )


def test_loss_terms_against_hand_computation(setup):
    modules, rollout = setup
    cfg = LossConfig(valid_coeff=0.7, blocking_coeff=0.3, critic_coeff=0.5, entropy_coeff=0.1)
    batch = with_advantage(modules, rollout, cfg)
    out = CrampLoss(modules, cfg)(batch)
    assert set(LOSS_TERMS) <= set(out.keys())
    with torch.no_grad(), set_recurrent_mode(True):
        td = modules.aux_heads(modules.value_head(modules.actor(modules.trunk(batch.clone()))))
    sig = torch.sigmoid
    y, x = batch[K.ACTION_MASK].float(), td[K.VALID_LOGITS]
    valid = -(y * sig(x).log() + (1 - y) * (1 - sig(x)).log()).mean()
    yb, xb = batch[K.BLOCKING], td[K.BLOCK_LOGITS]
    block = -(yb * sig(xb).log() + (1 - yb) * (1 - sig(xb)).log()).mean()
    torch.testing.assert_close(out["loss_valid"], 0.7 * valid, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["loss_blocking"], 0.3 * block, rtol=1e-5, atol=1e-6)
    adv = batch[ADVANTAGE].squeeze(-1)
    logits = td[K.LOGITS].masked_fill(~batch[K.ACTION_MASK], float("-inf"))
    log_p = logits.log_softmax(-1)
    taken = log_p.gather(-1, batch[K.ACTION].unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(out["loss_objective"], -(taken * adv).mean(), rtol=1e-5, atol=1e-6)
    entropy = -(log_p.exp() * log_p.nan_to_num(neginf=0.0)).sum(-1).mean()
    torch.testing.assert_close(out["entropy"], entropy, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["loss_entropy"], -0.1 * entropy, rtol=1e-5, atol=1e-6)
    critic = ((td[K.STATE_VALUE] - batch[VALUE_TARGET]) ** 2).mean()
    torch.testing.assert_close(out["loss_critic"], 0.5 * critic, rtol=1e-5, atol=1e-6)
    assert out["loss_imitation"] == 0 and out["demonstration_share"] == 0
    assert torch.isfinite(out["explained_variance"])


def test_demonstration_rows_train_imitation_only(setup):
    modules, rollout = setup
    loss = CrampLoss(modules, LossConfig())
    batch = with_advantage(modules, rollout)
    expert = torch.randint(0, 5, (ENVS, STEPS, AGENTS))
    batch[EXPERT_ACTION] = expert
    demo = torch.zeros(ENVS, STEPS, 1, dtype=torch.bool)
    demo[0] = True  # env 0 replays a demonstration
    batch[DEMONSTRATION] = demo
    mixed = loss(batch)
    rl_only = loss(batch[1:].exclude(DEMONSTRATION, EXPERT_ACTION))
    for term in ("loss_objective", "loss_entropy", "loss_critic"):
        torch.testing.assert_close(mixed[term], rl_only[term], rtol=1e-5, atol=1e-6)
    with torch.no_grad(), set_recurrent_mode(True):
        logits = modules.actor(modules.trunk(batch.clone()))[K.LOGITS][0]  # raw, unmasked
    ce = -logits.log_softmax(-1).gather(-1, expert[0].unsqueeze(-1)).mean()
    torch.testing.assert_close(mixed["loss_imitation"], ce, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(mixed["demonstration_share"], torch.tensor(1 / 3))
    # Validity and blocking use every row.
    full = loss(batch.exclude(DEMONSTRATION, EXPERT_ACTION))
    torch.testing.assert_close(mixed["loss_valid"], full["loss_valid"])
    all_demo = batch.clone()
    all_demo[DEMONSTRATION] = torch.ones(ENVS, STEPS, 1, dtype=torch.bool)
    demo_out = loss(all_demo)
    for term in ("loss_objective", "loss_entropy", "loss_critic"):
        assert demo_out[term] == 0
    with pytest.raises(KeyError, match="expert_action"):
        loss(batch.exclude(EXPERT_ACTION))


def test_gradients_reach_cnn_lstm_and_gnn(setup):
    modules, rollout = setup
    loss = CrampLoss(modules, LossConfig())
    batch = with_advantage(modules, rollout)
    parts = {
        "cnn": modules.trunk[0].module,
        "lstm": modules.trunk[2].lstm,
        "gnn": modules.trunk[3].module,
    }
    for term in ("loss_objective", "loss_critic", "loss_valid", "loss_blocking"):
        modules.network.zero_grad(set_to_none=True)
        loss(batch)[term].backward()
        for name, part in parts.items():
            grads = [p.grad for p in part.parameters()]
            assert all(g is not None for g in grads), f"{term}: no gradient into the {name}"
            assert sum(g.abs().sum() for g in grads) > 0, f"{term}: zero gradient in the {name}"


def test_recurrent_loss_on_stacked_worker_batches(setup):
    """Collectors stack [W, B, T]; the loss and the recurrent trunk accept the extra dim."""
    modules, rollout = setup
    batch = with_advantage(modules, torch.stack([rollout, rollout], 0))
    assert batch[ADVANTAGE].shape == (2, ENVS, STEPS, AGENTS, 1)
    out = CrampLoss(modules, LossConfig())(batch)
    flat = CrampLoss(modules, LossConfig())(with_advantage(modules, rollout))
    torch.testing.assert_close(out["loss_objective"], flat["loss_objective"], rtol=1e-5, atol=1e-6)


def test_normalised_advantage_and_unmasked_sampling(setup):
    modules, rollout = setup
    cfg = LossConfig(normalize_advantage=True)
    batch = with_advantage(modules, rollout, cfg)
    out = CrampLoss(modules, cfg)(batch)
    assert torch.isfinite(out["loss_objective"])
    unmasked = build_policy(dataclasses.replace(TINY, valid_actions_only=False), AGENTS)
    unmasked.network.load_state_dict(modules.network.state_dict())
    entropy = CrampLoss(unmasked, cfg)(batch)["entropy"]
    assert entropy > CrampLoss(modules, cfg)(batch)["entropy"]  # 5 actions vs the valid ones


def test_missing_advantage_is_reported(setup):
    modules, rollout = setup
    with pytest.raises(KeyError, match="compute_advantage"):
        CrampLoss(modules, LossConfig())(rollout)
