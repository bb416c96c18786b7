"""Decoding a policy's logits into actions (`cramp.policy.decoding`): greedy equals today's masked
argmax, sampling is seeded and follows the softmax, masks order allowed actions first, and bad
arguments are named before anything runs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import cramp
from cramp.envs.observe import CHANNEL_OBSTACLES
from cramp.instances import random_instance
from cramp.models import ModelConfig, build_policy
from cramp.policy import ActionDecoder, Execution, check_options

TINY = ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                   head_hidden=(16,))


def _inputs(seed: int, shape=(64, 8)):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(*shape, 5, generator=g)
    mask = torch.rand(*shape, 5, generator=g) > 0.4
    mask[..., 0] = True  # stay is always valid
    observation = (torch.rand(*shape, 4, 10, 10, generator=g) > 0.7).to(torch.uint8)
    return logits, mask, observation


def test_greedy_valid_is_the_masked_argmax_of_the_greedy_module() -> None:
    logits, mask, observation = _inputs(0)
    # Ties included: the greedy module's argmax takes the lowest index, and so must we.
    logits[:8] = torch.round(logits[:8])
    action, order = ActionDecoder(Execution(decode="greedy"), fov=10)(logits, mask, observation)
    expected = logits.masked_fill(~mask, float("-inf")).argmax(-1)
    assert torch.equal(action, expected)
    assert torch.equal(order[..., 0], action)


def test_order_is_a_permutation_with_allowed_actions_first() -> None:
    logits, mask, observation = _inputs(1)
    for execution in (Execution(decode="greedy"), Execution(decode="sample", temperature=0.5),
                      Execution(mask="walls"), Execution(mask="none"), Execution()):
        decoder = ActionDecoder(execution, fov=10)
        _, order = decoder(logits, mask, observation)
        assert torch.equal(order.sort(-1).values, torch.arange(5).expand_as(order))
        allowed = decoder.allowed(mask, observation).gather(-1, order)
        # Once a masked action appears, no allowed one follows.
        assert not (allowed[..., 1:] & ~allowed[..., :-1]).any()


def test_walls_mask_reads_the_obstacle_channel_next_to_the_agent() -> None:
    observation = torch.zeros(1, 1, 4, 10, 10, dtype=torch.uint8)
    observation[0, 0, CHANNEL_OBSTACLES, 4, 5] = 1  # the cell above the agent (window cell 5, 5)
    observation[0, 0, CHANNEL_OBSTACLES, 5, 6] = 1  # the cell to its right
    observation[0, 0, CHANNEL_OBSTACLES, 0, 0] = 1  # far away: irrelevant
    decoder = ActionDecoder(Execution(mask="walls"), fov=10)
    allowed = decoder.allowed(torch.zeros(1, 1, 5, dtype=torch.bool), observation)
    assert allowed.tolist() == [[[True, False, True, True, False]]]


def test_sampling_is_seeded_and_follows_the_tempered_softmax() -> None:
    logits = torch.tensor([[[2.0, 1.0, 0.0, -1.0, 0.5]]]).expand(20000, 1, 5)
    mask = torch.ones(20000, 1, 5, dtype=torch.bool)
    mask[:, :, 3] = False
    observation = torch.zeros(20000, 1, 4, 10, 10, dtype=torch.uint8)
    for temperature in (1.0, 0.5):
        execution = Execution(decode="sample", temperature=temperature, seed=3)
        a, _ = ActionDecoder(execution, fov=10)(logits, mask, observation)
        b, _ = ActionDecoder(execution, fov=10)(logits, mask, observation)
        assert torch.equal(a, b)
        counts = torch.bincount(a.reshape(-1), minlength=5).double() / a.numel()
        expected = torch.softmax(
            (logits[0, 0] / temperature).masked_fill(~mask[0, 0], float("-inf")), -1
        ).double()
        assert counts[3] == 0
        assert torch.allclose(counts, expected, atol=0.015), (counts, expected)
    other, _ = ActionDecoder(Execution(decode="sample", seed=4), fov=10)(logits, mask, observation)
    assert not torch.equal(other, a)


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"decode": "beam"}, "decode"),
        ({"mask": "all"}, "mask"),
        ({"shield": "lacam"}, "shield"),
        ({"temperature": 0.0}, "temperature"),
        ({"temperature": -1}, "temperature"),
        ({"temperature": float("nan")}, "temperature"),
        ({"max_steps": 0}, "max_steps"),
        ({"collision_system": "hard"}, "collision_system"),
    ],
)
def test_bad_execution_arguments_are_named(options, named) -> None:
    with pytest.raises(ValueError, match=named):
        check_options(**options)


def test_bad_arguments_fail_before_any_episode(monkeypatch: pytest.MonkeyPatch) -> None:
    """cramp.solve refuses bad execution values before loading a file or running an episode;
    execution keys on another planner are refused as not accepted."""
    import cramp.policy.planner as planner_module

    def must_not_run(*args, **kwargs):
        raise AssertionError("the policy ran despite a bad argument")

    monkeypatch.setattr(planner_module, "run_episodes", must_not_run)
    monkeypatch.setattr(planner_module, "load_policy", must_not_run)
    inst = random_instance(8, 0.0, 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="decode.*greedy, sample"):
        cramp.solve(inst, planner="policy", decode="argmax")
    with pytest.raises(ValueError, match="mask.*valid, walls, none"):
        cramp.solve(inst, planner="policy", mask="soft")
    with pytest.raises(ValueError, match="shield.*none, pibt"):
        cramp.solve(inst, planner="policy", shield="cbs")
    with pytest.raises(ValueError, match="temperature"):
        cramp.solve(inst, planner="policy", decode="sample", temperature=0)
    with pytest.raises(ValueError, match="shield"):
        cramp.solve(inst, planner="lacam", shield="pibt")


def test_acting_policy_greedy_matches_the_network_greedy_module() -> None:
    from cramp.models import policy_transforms
    from cramp.policy import acting_policy, episode_env

    instances = [random_instance(10, 0.2, 4, np.random.default_rng(s)) for s in range(6)]
    modules = build_policy(TINY, 4)
    env = episode_env(instances, None, "priority", 16, transform=policy_transforms(TINY, 4))
    td = env.reset()
    with torch.no_grad():
        ours = acting_policy(modules, Execution(decode="greedy"), fov=10)(td.clone())
        theirs = modules.greedy_policy(td.clone())
    assert torch.equal(ours.get(("agents", "action")), theirs.get(("agents", "action")))
    for key in (("next", "agents", "recurrent_state_h"), ("next", "agents", "recurrent_state_c")):
        assert torch.equal(ours.get(key), theirs.get(key))
