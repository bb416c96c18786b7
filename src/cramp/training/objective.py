"""The objective the loop optimises: :class:`cramp.objectives.CrampLoss` and its estimator.

Kept in one place so the loop only sees ``build_objective`` (loss module + advantage function)
and ``total_loss`` (the sum of the ``loss_*`` terms, paper eq. 6 plus imitation).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase

from cramp.models import CrampModules
from cramp.objectives import (
    LOSS_TERMS,
    CrampLoss,
    LossConfig,
    compute_advantage,
    make_value_estimator,
)

# Every named term the loss returns, logged as loss/<name>.
LOGGED_TERMS = (
    *(f"loss/{t.removeprefix('loss_')}" for t in LOSS_TERMS),
    "stats/entropy",
    "stats/explained_variance",
    "stats/demonstration_share",
)


def build_objective(
    modules: CrampModules, loss_cfg: LossConfig
) -> tuple[CrampLoss, Callable[[TensorDictBase], TensorDictBase]]:
    """The loss module and a function adding advantages / value targets to a batch."""
    estimator = make_value_estimator(loss_cfg, modules.critic)
    loss = CrampLoss(modules, loss_cfg)

    def advantage(batch: TensorDictBase) -> TensorDictBase:
        return compute_advantage(estimator, batch)

    return loss, advantage


def total_loss(terms: TensorDictBase) -> torch.Tensor:
    """Sum of the ``loss_*`` entries (the diagnostics are detached and not summed)."""
    return sum(v for k, v in terms.items() if k.startswith("loss_"))
