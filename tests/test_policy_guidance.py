"""Cost-to-go guidance of the ranking (``Execution.guidance``): the term read from the agent's
own cost-to-go channels, the ranking it gives (PIBT's candidate order, the policy breaking the
ties), the fast path equal to the TensorDict one, and the errors for a policy without those
channels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import cramp
from cramp.distances import bfs_distance_map
from cramp.envs.observe import CHANNEL_HEURISTIC
from cramp.instances import Instance, random_instance
from cramp.policy import ActionDecoder, Execution, check_guidance, check_options


def _observation(closer: list[list[int]]) -> torch.Tensor:
    """``[1, A, 8, 10, 10]``: zeros but the four cost-to-go flags at each agent's cell."""
    obs = torch.zeros(1, len(closer), CHANNEL_HEURISTIC + 4, 10, 10, dtype=torch.uint8)
    for agent, flags in enumerate(closer):
        for k, flag in enumerate(flags):
            obs[0, agent, CHANNEL_HEURISTIC + k, 5, 5] = flag
    return obs


def test_progress_is_plus_one_closer_minus_one_otherwise_zero_for_stay() -> None:
    decoder = ActionDecoder(Execution(guidance=1.0), fov=10)
    obs = _observation([[1, 0, 0, 1], [0, 0, 0, 0]])
    obs[0, 0, CHANNEL_HEURISTIC, 0, 0] = 1  # a flag away from the agent's cell is not read
    assert decoder.progress(obs).tolist() == [[[0, 1, -1, -1, 1], [0, -1, -1, -1, -1]]]


def test_large_guidance_ranks_closer_then_stay_then_farther_policy_breaking_ties() -> None:
    logits = torch.tensor([[[0.0, 0.5, 3.0, -1.0, 2.0]]])
    mask = torch.ones(1, 1, 5, dtype=torch.bool)
    obs = _observation([[1, 0, 0, 1]])  # up and right lead closer
    order = {g: ActionDecoder(Execution(decode="greedy", mask="none", guidance=g), fov=10)(
        logits, mask, obs)[1][0, 0].tolist() for g in (0.0, 1.0, 100.0)}
    assert order[0.0] == [2, 4, 1, 0, 3]  # the policy alone
    assert order[1.0] == [4, 2, 1, 0, 3]  # 2+1 beats 3-1, 0.5+1 ties 0 ... in score order
    assert order[100.0] == [4, 1, 0, 2, 3]  # closer (policy order), stay, farther (policy order)


def test_guidance_zero_is_the_unguided_decoder_and_masks_still_come_first() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 6, 5, generator=g)
    mask = torch.rand(3, 6, 5, generator=g) > 0.4
    mask[..., 0] = True
    obs = (torch.rand(3, 6, CHANNEL_HEURISTIC + 4, 10, 10, generator=g) > 0.5).to(torch.uint8)
    plain = ActionDecoder(Execution(seed=4), fov=10)(logits, mask, obs)
    zero = ActionDecoder(Execution(seed=4, guidance=0.0), fov=10)(logits, mask, obs)
    assert all(torch.equal(a, b) for a, b in zip(plain, zero, strict=True))
    decoder = ActionDecoder(Execution(seed=4, guidance=50.0), fov=10)
    _, order = decoder(logits, mask, obs)
    allowed = mask.gather(-1, order)
    assert not (allowed[..., 1:] & ~allowed[..., :-1]).any()


def test_guidance_without_cost_to_go_channels_is_refused() -> None:
    decoder = ActionDecoder(Execution(guidance=1.0), fov=10)
    obs = torch.zeros(1, 2, 4, 10, 10, dtype=torch.uint8)
    with pytest.raises(ValueError, match="heuristic_channels"):
        decoder(torch.zeros(1, 2, 5), torch.ones(1, 2, 5, dtype=torch.bool), obs)
    with pytest.raises(ValueError, match="run.pt: guidance=2 needs the cost-to-go channels"):
        check_guidance(Execution(guidance=2.0), heuristic_channels=False, where="run.pt")
    check_guidance(Execution(guidance=0.0), heuristic_channels=False, where="run.pt")


@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf"), True, "2"])
def test_bad_guidance_is_named(value) -> None:
    with pytest.raises(ValueError, match="argument 'guidance' must be a finite number >= 0"):
        check_options(guidance=value)


def test_label_and_record_name_the_guidance() -> None:
    assert Execution(shield="pibt", mask="walls", guidance=3).label() == \
        "sample(T=1)/walls+pibt+g3"
    assert Execution().label() == "sample(T=1)/valid"
    assert Execution(guidance=0.5).as_dict()["guidance"] == 0.5


def _single_agent(size: int, seed: int) -> Instance:
    return random_instance(size, 0.3, 1, np.random.default_rng(seed))


@pytest.mark.parametrize("shield", ["none", "pibt"])
def test_one_agent_under_strong_guidance_walks_a_shortest_path(shield: str) -> None:
    """With one agent nothing blocks it, so every step must shorten its BFS distance: the
    shipped policy under guidance reaches its goal in exactly that distance."""
    for seed in range(3):
        instance = _single_agent(12, seed)
        start = tuple(int(v) for v in instance.starts[0])
        goal = tuple(int(v) for v in instance.goals[0])
        distance = int(bfs_distance_map(instance.grid, goal)[start])
        solution = cramp.solve(instance, planner="policy", mask="walls", shield=shield,
                               guidance=100.0, seed=seed)
        assert solution.success and solution.makespan == distance


def test_guidance_leaves_a_float_observation_as_it_was() -> None:
    obs = _observation([[1, 0, 0, 1]]).to(torch.float32)
    before = obs.clone()
    ActionDecoder(Execution(guidance=2.0), fov=10)(
        torch.zeros(1, 1, 5), torch.ones(1, 1, 5, dtype=torch.bool), obs)
    assert torch.equal(obs, before)


def test_guided_rows_are_their_own_kind() -> None:
    from cramp.evaluation.tables import ROW_KINDS, row_kind

    assert "guided" in ROW_KINDS
    assert row_kind("policy", shielded=True, guided=True) == "guided"
    assert row_kind("policy", guided=True) == "guided"
    assert row_kind("policy", shielded=True) == "shielded"
    assert row_kind("pibt", guided=True) == "no learning"
