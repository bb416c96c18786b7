"""The CRAMP multi-loss objective (paper III-B eqs. 2-6, III-C demonstration learning).

One recurrent trunk pass per minibatch feeds every head, so the actor, critic, validity and
blocking terms all train the shared CNN / LSTM / GNN. Rows (env steps) of a demonstration
episode train only the imitation cross-entropy; RL rows only the actor-critic terms; the
validity and blocking BCEs use every row.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import set_recurrent_mode
from torchrl.objectives import LossModule

from cramp.contracts import DEMONSTRATION, EXPERT_ACTION
from cramp.models import CrampModules, keys
from cramp.objectives.config import LossConfig
from cramp.objectives.value import ADVANTAGE, VALUE_TARGET

__all__ = ["CrampLoss", "DEMONSTRATION", "EXPERT_ACTION", "LOSS_TERMS"]

# DEMONSTRATION: root bool [*B, T, 1], the step belongs to a demonstration; EXPERT_ACTION:
# int64 [*B, T, A]. Both defined in `cramp.contracts`.
LOSS_TERMS = (
    "loss_objective",
    "loss_entropy",
    "loss_critic",
    "loss_valid",
    "loss_blocking",
    "loss_imitation",
)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` where ``mask``; 0 (still in the graph) when nothing is selected.

    ``where`` rather than a product: a masked-out ``-inf`` log-prob must not turn into NaN.
    """
    total = torch.where(mask, values, torch.zeros_like(values)).sum()
    return total / mask.sum().clamp_min(1)


def _explained_variance(
    value: torch.Tensor, target: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """``1 - Var(target - value) / Var(target)`` over the masked entries (NaN if Var = 0)."""
    count = mask.sum().clamp_min(1)

    def variance(x: torch.Tensor) -> torch.Tensor:
        mean = _masked_mean(x, mask)
        return torch.where(mask, (x - mean) ** 2, torch.zeros_like(x)).sum() / count

    return 1.0 - variance(target - value) / variance(target)


class CrampLoss(LossModule):
    """``forward(batch) -> TensorDict`` of the terms in ``LOSS_TERMS`` plus diagnostics.

    ``batch`` is a ``[*B, T]`` collected batch (time last) that already carries
    ``("agents","advantage")`` and ``("agents","value_target")`` from
    :func:`cramp.objectives.compute_advantage`. Optional keys: root ``demonstration`` bool
    ``[*B, T, 1]`` and ``("agents","expert_action")`` int64 ``[*B, T, A]``. The total loss is the
    sum of the ``loss_*`` entries; ``entropy``, ``explained_variance`` and
    ``demonstration_share`` are detached diagnostics.
    """

    def __init__(self, modules: CrampModules, loss_cfg: LossConfig) -> None:
        super().__init__()
        self.cfg = loss_cfg.validate()
        self.trunk = modules.trunk
        self.actor = modules.actor
        self.value_head = modules.value_head
        self.aux_heads = modules.aux_heads
        self.sample_valid_only = keys.ACTION_MASK in self.actor.in_keys

    def _entropy(self, logits: torch.Tensor, action_mask: torch.Tensor) -> torch.Tensor:
        # Exact entropy of the sampling distribution; masked actions have p = 0 and add nothing.
        if not self.sample_valid_only:
            action_mask = torch.ones_like(action_mask)
        log_p = torch.log_softmax(logits.masked_fill(~action_mask, float("-inf")), dim=-1)
        return -(log_p.exp() * log_p.masked_fill(~action_mask, 0.0)).sum(-1)

    def forward(self, batch: TensorDictBase) -> TensorDict:
        present = set(batch.keys(True, True))
        missing = [k for k in (ADVANTAGE, VALUE_TARGET, keys.ACTION) if k not in present]
        if missing:
            raise KeyError(
                f"CrampLoss: batch lacks {missing}; run cramp.objectives.compute_advantage first"
            )
        td = batch.exclude(keys.LOGITS, keys.STATE_VALUE, keys.VALID_LOGITS, keys.BLOCK_LOGITS)
        with set_recurrent_mode(True):
            td = self.trunk(td)
        dist = self.actor.get_dist(td)
        log_prob = dist.log_prob(td.get(keys.ACTION))  # [*B, T, A]
        logits = td.get(keys.LOGITS)  # raw head output, unmasked
        action_mask = td.get(keys.ACTION_MASK)
        entropy = self._entropy(logits, action_mask)
        value = self.value_head(td).get(keys.STATE_VALUE).squeeze(-1)
        aux = self.aux_heads(td)

        demo = td.get(DEMONSTRATION, None)
        if demo is None:
            demo_rows = torch.zeros_like(log_prob, dtype=torch.bool)
        else:
            demo_rows = demo.to(torch.bool).expand(*log_prob.shape[:-1], 1).expand_as(log_prob)
        rl_rows = ~demo_rows

        advantage = td.get(ADVANTAGE).squeeze(-1)
        if self.cfg.normalize_advantage and rl_rows.sum() > 1:
            mean = _masked_mean(advantage, rl_rows)
            std = _masked_mean((advantage - mean) ** 2, rl_rows).sqrt()
            advantage = (advantage - mean) / std.clamp_min(1e-8)
        target = td.get(VALUE_TARGET).squeeze(-1)

        cfg = self.cfg
        out = {
            "loss_objective": cfg.policy_coeff
            * _masked_mean(-log_prob * advantage.detach(), rl_rows),
            "loss_entropy": -cfg.entropy_coeff * _masked_mean(entropy, rl_rows),
            "loss_critic": cfg.critic_coeff * _masked_mean((value - target) ** 2, rl_rows),
            "loss_valid": cfg.valid_coeff
            * F.binary_cross_entropy_with_logits(
                aux.get(keys.VALID_LOGITS), action_mask.to(logits.dtype)
            ),
            "loss_blocking": cfg.blocking_coeff
            * F.binary_cross_entropy_with_logits(
                aux.get(keys.BLOCK_LOGITS), td.get(keys.BLOCKING).to(logits.dtype)
            ),
            "loss_imitation": cfg.imitation_coeff * self._imitation(td, logits, demo_rows),
            "entropy": _masked_mean(entropy, rl_rows).detach(),
            "explained_variance": _explained_variance(value, target, rl_rows).detach(),
            "demonstration_share": demo_rows.to(logits.dtype).mean().detach(),
        }
        return TensorDict(out, batch_size=[])

    @staticmethod
    def _imitation(
        td: TensorDictBase, logits: torch.Tensor, demo_rows: torch.Tensor
    ) -> torch.Tensor:
        """Cross-entropy of the raw policy to the expert's action on demonstration rows.

        Raw logits, not the masked distribution: the expert may take a move the validity rule
        forbids (the reverse of the last move), which a mask would make infinitely unlikely.
        """
        if not demo_rows.any():
            return logits.sum() * 0.0
        expert = td.get(EXPERT_ACTION, None)
        if expert is None:
            raise KeyError(
                f"CrampLoss: the batch has demonstration rows but no {EXPERT_ACTION} key"
            )
        ce = F.cross_entropy(logits.flatten(0, -2), expert.flatten(), reduction="none")
        return _masked_mean(ce.view_as(demo_rows), demo_rows)
