"""The CRAMP multi-loss objective (paper III-B, III-C).

Interface (what the training pipeline uses)::

    from cramp.objectives import LossConfig, loss_preset, CrampLoss, make_value_estimator
    from cramp.objectives import compute_advantage

    loss_cfg = loss_preset("cramp")          # or "primal" (0.5 value/valid/blocking, 0.01 entropy)
    estimator = make_value_estimator(loss_cfg, modules.critic)   # modules = build_policy(...)
    loss = CrampLoss(modules, loss_cfg)
    batch = compute_advantage(estimator, batch)      # [*B, T] collected batch, no grad
    for seqs in minibatches_over_sequences(batch):   # keep T whole (recurrent)
        terms = loss(seqs)
        total = sum(v for k, v in terms.items() if k.startswith("loss_"))

Offline behaviour cloning on replayed expert episodes: ``ImitationLoss`` (imitation.py).

Terms: loss_objective, loss_entropy, loss_critic, loss_valid, loss_blocking, loss_imitation;
diagnostics: entropy, explained_variance, demonstration_share. Demonstration steps are marked
by a root ``demonstration`` bool [*B, T, 1] and carry ``("agents","expert_action")`` int64.
"""

from cramp.objectives.config import LOSS_PRESETS, VALUE_ESTIMATORS, LossConfig, loss_preset
from cramp.objectives.imitation import IMITATION_TERMS, ImitationLoss
from cramp.objectives.loss import DEMONSTRATION, EXPERT_ACTION, LOSS_TERMS, CrampLoss
from cramp.objectives.value import (
    ADVANTAGE,
    VALUE_TARGET,
    compute_advantage,
    make_value_estimator,
)

__all__ = [
    "ADVANTAGE",
    "DEMONSTRATION",
    "EXPERT_ACTION",
    "IMITATION_TERMS",
    "LOSS_PRESETS",
    "LOSS_TERMS",
    "VALUE_ESTIMATORS",
    "VALUE_TARGET",
    "CrampLoss",
    "ImitationLoss",
    "LossConfig",
    "compute_advantage",
    "loss_preset",
    "make_value_estimator",
]
