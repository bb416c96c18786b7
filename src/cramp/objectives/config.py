"""Coefficients of the CRAMP multi-loss objective and its value estimator (paper III-B, III-C).

Pure dataclass: no torch, no hydra. The presets are the ``conf/loss/*.yaml`` files
(`LOSS_PRESETS`, read with OmegaConf on first use).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from cramp.config_tree import OptionPresets

__all__ = ["LossConfig", "LOSS_PRESETS", "loss_preset", "VALUE_ESTIMATORS"]

VALUE_ESTIMATORS = ("gae", "td_lambda", "nstep")


@dataclass
class LossConfig:
    """Weights of ``L_total = L_pi + L_value + L_block + L_valid`` (paper eq. 6) plus imitation.

    The paper writes every weight as 1 and the entropy weight only as a "small" epsilon; the
    epsilon default (0.01) and gamma (0.95) are PRIMAL's, whose loss CRAMP extends.

    Attributes:
        policy_coeff: weight of ``-log pi(a_t|o_t) A_t`` (paper eq. 3).
        entropy_coeff: epsilon, weight of the entropy bonus inside ``L_pi``.
        critic_coeff: weight of ``(V(o_t) - R_t)^2`` (paper eq. 2).
        valid_coeff: weight of the action-validity BCE against ``("agents","action_mask")``.
        blocking_coeff: weight of the blocking BCE against ``("agents","blocking")`` (eq. 5).
        imitation_coeff: weight of the cross-entropy to the expert's action on demonstration
            rows (paper III-C).
        imitation_ranking: share ``s`` in [0, 1) of the imitation target given to the
            static BFS cost-to-go ranking of all five actions
            (:func:`cramp.objectives.imitation.cost_to_go_ranking`; needs
            ``env.heuristic_channels``); 0 is the plain one-hot cross-entropy.
        value_estimator: ``"nstep"`` (eq. 4: returns bootstrapped at the end of the collected
            segment, TorchRL's TD(1)), ``"gae"`` or ``"td_lambda"``.
        gamma: discount; lmbda: the lambda of ``gae`` / ``td_lambda``.
        normalize_advantage: standardise advantages over the RL rows of each minibatch.
    """

    policy_coeff: float = 1.0
    entropy_coeff: float = 0.01
    critic_coeff: float = 1.0
    valid_coeff: float = 1.0
    blocking_coeff: float = 1.0
    imitation_coeff: float = 1.0
    imitation_ranking: float = 0.0
    value_estimator: str = "nstep"
    gamma: float = 0.95
    lmbda: float = 0.95
    normalize_advantage: bool = False

    def validate(self) -> LossConfig:
        """Raise ``ValueError`` listing every invalid field at once; return ``self`` if valid."""
        errors: list[str] = []
        for name in (
            "policy_coeff",
            "entropy_coeff",
            "critic_coeff",
            "valid_coeff",
            "blocking_coeff",
            "imitation_coeff",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                errors.append(f"loss.{name} must be a number >= 0, got {value!r}")
        share = self.imitation_ranking
        if isinstance(share, bool) or not isinstance(share, (int, float)) or not 0 <= share < 1:
            errors.append(f"loss.imitation_ranking must be in [0, 1), got {share!r}")
        if self.value_estimator not in VALUE_ESTIMATORS:
            errors.append(
                f"loss.value_estimator must be one of {list(VALUE_ESTIMATORS)}, "
                f"got {self.value_estimator!r}"
            )
        for name in ("gamma", "lmbda"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not 0 <= value <= 1
            ):
                errors.append(f"loss.{name} must be in [0, 1], got {value!r}")
        if not isinstance(self.normalize_advantage, bool):
            errors.append(
                f"loss.normalize_advantage must be a bool, got {self.normalize_advantage!r}"
            )
        if errors:
            raise ValueError("invalid loss config:\n  " + "\n  ".join(errors))
        return self


def _from_yaml(values: dict) -> LossConfig:
    return LossConfig(**values)


LOSS_PRESETS: Mapping[str, LossConfig] = OptionPresets("loss", _from_yaml)
"""Option name -> config, read from ``conf/loss/*.yaml`` (the one source): ``default`` and
``cramp`` the paper's coefficients, ``primal`` PRIMAL's (ACNet.py: 0.5 value + policy + 0.5
valid - 0.01 entropy + 0.5 blocking), ``gae`` the paper's with GAE advantages."""


def loss_preset(name: str) -> LossConfig:
    """Return a fresh copy of a named preset (``cramp``, ``primal``, ``gae``, ``default``: the
    ``conf/loss/<name>.yaml`` options)."""
    try:
        return dataclasses.replace(LOSS_PRESETS[name])
    except KeyError:
        raise ValueError(
            f"unknown loss preset {name!r}; choose one of {sorted(LOSS_PRESETS)}"
        ) from None
