"""Behaviour cloning on recorded expert episodes (paper III-C, offline).

The online objective (:class:`cramp.objectives.CrampLoss`) learns from demonstrations mixed
into RL batches. Offline pretraining instead trains on whole expert episodes replayed through
the env, so the LSTM sees the same observation sequences it will see when acting. The terms are
the demonstration-side terms of the paper's objective: the imitation cross-entropy, the
validity and blocking BCEs, and the value regression (on the episode's discounted return, so
the critic starts RL fine-tuning calibrated rather than random).

Batches are ``[E, T]`` (episodes, time) padded to a common length; the root bool ``step_valid``
``[E, T, 1]`` marks the real steps, and only those enter any mean.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import set_recurrent_mode
from torchrl.objectives import LossModule

from cramp.contracts import EXPERT_ACTION, MOVE_DELTA_TUPLES
from cramp.envs.observe import CHANNEL_HEURISTIC, CHANNEL_OBSTACLES
from cramp.models import CrampModules, keys
from cramp.objectives.config import LossConfig

__all__ = ["IMITATION_TERMS", "RANKING_TEMPERATURE", "RETURN", "STEP_VALID", "ImitationLoss",
           "cost_to_go_ranking"]

STEP_VALID = "step_valid"  # root bool [E, T, 1]: a real (not padding) step of the episode
RETURN = keys.agent_key("return")  # float32 [E, T, A, 1]: discounted return from step t on
IMITATION_TERMS = ("loss_imitation", "loss_valid", "loss_blocking", "loss_critic")


# Moves as (row, col) offsets from the agent's window cell, in action order 1..4.
_MOVES = MOVE_DELTA_TUPLES
RANKING_TEMPERATURE = 0.5
"""Softness of :func:`cost_to_go_ranking`: with costs -1 / 0 / +1 one rank apart weighs
e^2 ~ 7.4 times the next."""


def cost_to_go_ranking(observation: torch.Tensor) -> torch.Tensor:
    """The static BFS cost-to-go of each of the five actions as a distribution, ``[*, 5]``.

    Read from the agent's own observation with the heuristic channels (``uint8[*, 8, fov,
    fov]``, :mod:`cramp.envs.observe`): at the agent's window cell, channel ``4 + k`` says
    whether move ``k`` shortens the BFS distance to its goal. On a 4-connected grid any free
    neighbour is one step closer or one step further, so the change of distance is -1 for
    those moves, 0 for staying and +1 for the other free moves; a move into an obstacle (or off
    the map) gets probability 0. The target is ``softmax(-change / RANKING_TEMPERATURE)`` over
    the rest: the whole ranking a PIBT-style shield (CS-PIBT, Veerapaneni et al., 2024) or a
    sampled decoding consumes, good moves first, staying next, detours last.
    """
    channels = observation.shape[-3]
    if channels < CHANNEL_HEURISTIC + 4:
        raise ValueError(
            "loss.imitation_ranking needs the cost-to-go observation channels "
            f"(env.heuristic_channels=true, 8 channels); the observation has {channels}"
        )
    c = observation.shape[-1] // 2
    toward = torch.stack(
        [observation[..., CHANNEL_HEURISTIC + k, c, c] != 0 for k in range(4)], dim=-1)
    wall = torch.stack(
        [observation[..., CHANNEL_OBSTACLES, c + dr, c + dc] != 0 for dr, dc in _MOVES], dim=-1)
    change = torch.where(toward, -1.0, 1.0)
    change = torch.cat([torch.zeros_like(change[..., :1]), change], dim=-1)
    blocked = torch.cat([torch.zeros_like(wall[..., :1]), wall], dim=-1)
    score = (-change / RANKING_TEMPERATURE).masked_fill(blocked, float("-inf"))
    return torch.softmax(score, dim=-1)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    total = torch.where(mask, values, torch.zeros_like(values)).sum()
    return total / mask.sum().clamp_min(1)


class ImitationLoss(LossModule):
    """``forward(batch) -> TensorDict`` of ``IMITATION_TERMS`` plus ``accuracy`` (detached).

    ``batch``: ``[E, T]`` with the policy's inputs, ``("agents","expert_action")`` int64
    ``[E, T, A]``, ``("agents","blocking")``, root ``step_valid`` and, when
    ``loss_cfg.critic_coeff > 0``, ``("agents","return")``. Coefficients are the loss config's
    ``imitation_coeff``, ``valid_coeff``, ``blocking_coeff`` and ``critic_coeff``.

    With ``loss_cfg.imitation_ranking`` = ``s`` > 0 the cross-entropy's target is
    ``(1 - s) * onehot(expert) + s * cost_to_go_ranking(observation)``: the expert's action
    stays first while the other four are ordered by their cost-to-go, instead of being pushed
    down alike (a single label says nothing about the second choice that a shield or a
    sampled decoding falls back on).

    ``accuracy`` is the share of real agent-steps on which the greedy (masked where the model
    masks) action equals the expert's: the quantity that decides greedy success.
    """

    def __init__(self, modules: CrampModules, loss_cfg: LossConfig, masked_greedy: bool,
                 detach_critic: bool = False) -> None:
        super().__init__()
        # detach_critic: the value head regresses on a detached embedding. Demonstration
        # returns (~+20 at the team reward) give a squared error that would otherwise swamp the
        # imitation gradient in the shared trunk; detached, the critic is fitted for RL
        # fine-tuning while the trunk learns from the imitation terms alone.
        self.detach_critic = bool(detach_critic)
        self.cfg = loss_cfg.validate()
        self.trunk = modules.trunk
        self.actor = modules.actor
        self.value_head = modules.value_head
        self.aux_heads = modules.aux_heads
        self.masked_greedy = bool(masked_greedy)

    def forward(self, batch: TensorDictBase) -> TensorDict:
        for key in (EXPERT_ACTION, STEP_VALID, keys.BLOCKING):
            if key not in batch.keys(True, True):
                raise KeyError(f"ImitationLoss: batch lacks {key!r}")
        td = batch.exclude(keys.LOGITS, keys.STATE_VALUE, keys.VALID_LOGITS, keys.BLOCK_LOGITS)
        with set_recurrent_mode(True):
            td = self.trunk(td)
        self.actor.get_dist(td)  # writes the raw logits into td; nothing is sampled
        logits = td.get(keys.LOGITS)  # [E, T, A, 5], raw
        expert = td.get(EXPERT_ACTION)
        steps = td.get(STEP_VALID).to(torch.bool)  # [E, T, 1]
        rows = steps.expand_as(expert)  # [E, T, A]
        target = F.one_hot(expert, logits.shape[-1]).to(logits.dtype)
        share = float(self.cfg.imitation_ranking)
        if share > 0:
            ranking = cost_to_go_ranking(td.get(keys.OBSERVATION)).to(logits.dtype)
            target = (1.0 - share) * target + share * ranking
        ce = F.cross_entropy(logits.flatten(0, -2), target.flatten(0, -2), reduction="none")
        aux = self.aux_heads(td)
        action_mask = td.get(keys.ACTION_MASK)
        valid_bce = F.binary_cross_entropy_with_logits(
            aux.get(keys.VALID_LOGITS), action_mask.to(logits.dtype), reduction="none"
        ).mean(-1)
        block_bce = F.binary_cross_entropy_with_logits(
            aux.get(keys.BLOCK_LOGITS), td.get(keys.BLOCKING).to(logits.dtype), reduction="none"
        ).squeeze(-1)
        cfg = self.cfg
        out = {
            "loss_imitation": cfg.imitation_coeff * _masked_mean(ce.view_as(rows), rows),
            "loss_valid": cfg.valid_coeff * _masked_mean(valid_bce, rows),
            "loss_blocking": cfg.blocking_coeff * _masked_mean(block_bce, rows),
        }
        if cfg.critic_coeff > 0 and RETURN in td.keys(True, True):
            critic_in = td
            if self.detach_critic:
                critic_in = td.select(keys.EMBEDDING).apply(torch.Tensor.detach)
            value = self.value_head(critic_in).get(keys.STATE_VALUE).squeeze(-1)
            target = td.get(RETURN).squeeze(-1)
            out["loss_critic"] = cfg.critic_coeff * _masked_mean((value - target) ** 2, rows)
        else:
            out["loss_critic"] = logits.sum() * 0.0
        greedy_logits = logits.detach()
        if self.masked_greedy:
            greedy_logits = greedy_logits.masked_fill(~action_mask, float("-inf"))
        hit = (greedy_logits.argmax(-1) == expert).to(logits.dtype)
        out["accuracy"] = _masked_mean(hit, rows).detach()
        return TensorDict(out, batch_size=[])
