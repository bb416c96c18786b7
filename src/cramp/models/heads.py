"""Fully connected layers after the [LSTM, GNN] concatenation, and the greedy action rule.

Paper III-B / Fig. 3: the concatenated feature vector goes through fully connected layers that
predict the action logits (5), the value (1), the action validity (5) and blocking (1).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ConcatMLP", "GreedyAction"]


class ConcatMLP(nn.Module):
    """Concatenate the inputs on the last dim and apply Linear+ReLU layers of ``hidden`` widths.

    With ``hidden == ()`` the concatenation itself is the output.
    """

    def __init__(self, in_features: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = in_features
        for out in hidden:
            layers += [nn.Linear(width, out), nn.ReLU()]
            width = out
        self.layers = nn.Sequential(*layers)
        self.out_features = width

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.layers(torch.cat(inputs, dim=-1) if len(inputs) > 1 else inputs[0])


class GreedyAction(nn.Module):
    """Argmax action, optionally over valid actions only; deterministic in any exploration mode.

    A plain module rather than a distribution's mode, so a collector's ``RANDOM`` exploration
    context cannot turn evaluation into sampling.
    """

    def __init__(self, masked: bool) -> None:
        super().__init__()
        self.masked = masked

    def forward(
        self, logits: torch.Tensor, action_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        if self.masked:
            if action_mask is None:
                raise KeyError("GreedyAction(masked=True) needs ('agents','action_mask')")
            logits = logits.masked_fill(~action_mask, float("-inf"))
        return logits.argmax(dim=-1)
