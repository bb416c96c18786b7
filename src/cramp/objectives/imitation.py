"""Behaviour cloning on recorded expert episodes (paper III-C, offline; issue 8 "pretraining").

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

from cramp.models import CrampModules, keys
from cramp.objectives.config import LossConfig
from cramp.objectives.loss import EXPERT_ACTION

__all__ = ["IMITATION_TERMS", "RETURN", "STEP_VALID", "ImitationLoss"]

STEP_VALID = "step_valid"  # root bool [E, T, 1]: a real (not padding) step of the episode
RETURN = keys.agent_key("return")  # float32 [E, T, A, 1]: discounted return from step t on
IMITATION_TERMS = ("loss_imitation", "loss_valid", "loss_blocking", "loss_critic")


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    total = torch.where(mask, values, torch.zeros_like(values)).sum()
    return total / mask.sum().clamp_min(1)


class ImitationLoss(LossModule):
    """``forward(batch) -> TensorDict`` of ``IMITATION_TERMS`` plus ``accuracy`` (detached).

    ``batch``: ``[E, T]`` with the policy's inputs, ``("agents","expert_action")`` int64
    ``[E, T, A]``, ``("agents","blocking")``, root ``step_valid`` and, when
    ``loss_cfg.critic_coeff > 0``, ``("agents","return")``. Coefficients are the loss config's
    ``imitation_coeff``, ``valid_coeff``, ``blocking_coeff`` and ``critic_coeff``.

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
        ce = F.cross_entropy(logits.flatten(0, -2), expert.flatten(), reduction="none")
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
