"""Widths and switches of the CRAMP policy network (paper III-B, III-F, Fig. 3).

Pure dataclass: no torch, no hydra, so the training config schema can reuse it as is. The
presets are the ``conf/model/*.yaml`` files (`MODEL_PRESETS`, read with OmegaConf on first
use).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import cast

from cramp.config_tree import OptionPresets

__all__ = ["ModelConfig", "MODEL_PRESETS", "model_preset"]

_POSITIVE_INTS = (
    "observation_channels", "goal_embedding", "feature_dim", "lstm_hidden", "lstm_layers",
    "gnn_hops",
)


@dataclass
class ModelConfig:
    """Sizes of the CNN -> LSTM -> GNN -> heads stack.

    Attributes:
        observation_channels: channels of the env's observation the CNN reads: 4 (PRIMAL's
            view, the paper's) or 8 with the env's cost-to-go channels
            (``EnvConfig.heuristic_channels``; the training config reports a mismatch).
        conv_channels: output channels of the two [Conv-Conv-Conv-ReLU-MaxPool] blocks.
        goal_embedding: width of the small FC that encodes the goal vector before the merge.
        feature_dim: the merged per-agent feature vector (512 in the paper); it feeds the LSTM
            and is the GNN node feature.
        lstm_hidden: LSTM hidden size (512 in the paper).
        lstm_layers: stacked LSTM layers.
        use_gnn: False gives the "w/o GNN" ablation (paper Table II).
        gnn_dims: output widths of the graph-filter layers; the last one is the paper's 128.
        gnn_hops: K of each TAGConv filter H_l(A) = sum_k h_k A^k (hops of local exchange).
        head_hidden: widths of the fully connected layers after [LSTM, mean GNN] concatenation.
        valid_actions_only: sample only valid actions during training (PRIMAL does).
        greedy_valid_only: mask invalid actions in the greedy evaluation policy (PRIMAL's tester
            does not: its argmax may pick an invalid move, which then just fails).
    """

    observation_channels: int = 4
    conv_channels: tuple[int, int] = (16, 32)
    goal_embedding: int = 12
    feature_dim: int = 128
    lstm_hidden: int = 128
    lstm_layers: int = 1
    use_gnn: bool = True
    gnn_dims: tuple[int, ...] = (64,)
    gnn_hops: int = 2
    head_hidden: tuple[int, ...] = (128,)
    valid_actions_only: bool = True
    greedy_valid_only: bool = True

    def __post_init__(self) -> None:
        # Hydra/OmegaConf hand lists over; keep tuples so configs compare and hash alike.
        # Two widths; the length is checked in validation below.
        self.conv_channels = cast("tuple[int, int]", tuple(self.conv_channels))
        self.gnn_dims = tuple(self.gnn_dims)
        self.head_hidden = tuple(self.head_hidden)

    def validate(self) -> ModelConfig:
        """Raise ``ValueError`` listing every invalid field at once; return ``self`` if valid."""
        errors: list[str] = []
        for name in _POSITIVE_INTS:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                errors.append(f"model.{name} must be a positive int, got {value!r}")
        if len(self.conv_channels) != 2:
            errors.append(
                f"model.conv_channels must hold 2 widths (one per CNN block), "
                f"got {list(self.conv_channels)}"
            )
        for name in ("conv_channels", "gnn_dims", "head_hidden"):
            for i, width in enumerate(getattr(self, name)):
                if not isinstance(width, int) or isinstance(width, bool) or width < 1:
                    errors.append(f"model.{name}[{i}] must be a positive int, got {width!r}")
        if self.use_gnn and not self.gnn_dims:
            errors.append("model.gnn_dims must not be empty when model.use_gnn is true")
        for name in ("use_gnn", "valid_actions_only", "greedy_valid_only"):
            if not isinstance(getattr(self, name), bool):
                errors.append(f"model.{name} must be a bool, got {getattr(self, name)!r}")
        if errors:
            raise ValueError("invalid model config:\n  " + "\n  ".join(errors))
        return self

    @property
    def gnn_out_dim(self) -> int:
        """Width the GNN adds to the head input (0 without the GNN)."""
        return self.gnn_dims[-1] if self.use_gnn else 0


def _from_yaml(values: dict) -> ModelConfig:
    return ModelConfig(**values)


MODEL_PRESETS: Mapping[str, ModelConfig] = OptionPresets("model", _from_yaml)
"""Option name -> config, read from ``conf/model/*.yaml`` (the one source; ``default`` is the
CPU-sized network, ``cramp`` the paper's sizes, ``cramp_no_gnn`` / ``no_gnn`` the "w/o GNN"
ablation at either size, ``tiny`` the CI network)."""


def model_preset(name: str) -> ModelConfig:
    """A fresh copy of a named preset: ``default``, ``cramp``, ``cramp_no_gnn``, ``no_gnn``,
    ``tiny`` (the ``conf/model/<name>.yaml`` options)."""
    try:
        return dataclasses.replace(MODEL_PRESETS[name])
    except KeyError:
        raise ValueError(
            f"unknown model preset {name!r}; choose one of {sorted(MODEL_PRESETS)}"
        ) from None
