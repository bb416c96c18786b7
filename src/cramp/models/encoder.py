"""Per-agent observation encoder: CNN over the 4x10x10 view merged with the goal vector.

Paper III-B / Fig. 3: two blocks of [Conv2D-Conv2D-Conv2D-ReLU-MaxPool], output merged with the
goal vector into the feature vector (512 in the paper) that feeds both the LSTM and the GNN.
The view has 4 channels (PRIMAL's, the paper's) or 8 with the env's cost-to-go channels
(``EnvConfig.heuristic_channels``, ``ModelConfig.observation_channels = 8``).
"""

from __future__ import annotations

import torch
from torch import nn

from cramp.models.keys import GOAL_VECTOR_SIZE, OBSERVATION_SHAPE

__all__ = ["ObservationEncoder"]


def _conv_block(in_channels: int, out_channels: int) -> nn.Sequential:
    # The paper lists a single ReLU per block; a ReLU after every conv is used instead, as in
    # PRIMAL whose network Fig. 3 follows: three purely linear 3x3 convs would collapse into one
    # linear 7x7 filter and the depth would buy nothing.
    layers: list[nn.Module] = []
    for i in range(3):
        layers += [
            nn.Conv2d(in_channels if i == 0 else out_channels, out_channels, 3, padding=1),
            nn.ReLU(),
        ]
    layers.append(nn.MaxPool2d(2))
    return nn.Sequential(*layers)


class ObservationEncoder(nn.Module):
    """``(observation uint8 [*B, C, 10, 10], goal_vector [*B, 3]) -> features [*B, feature_dim]``.

    ``C = observation_channels`` (`ModelConfig.observation_channels`): 4, PRIMAL's view
    (``OBSERVATION_SHAPE``), or 8 with the env's cost-to-go channels. Works for any leading batch
    dims. The uint8 observation is converted to float here so the collected batches stay 4x
    smaller than float32 frames.
    """

    def __init__(
        self,
        conv_channels: tuple[int, int],
        goal_embedding: int,
        feature_dim: int,
        observation_channels: int = OBSERVATION_SHAPE[0],
    ) -> None:
        super().__init__()
        c1, c2 = conv_channels
        self.observation_shape = (int(observation_channels), *OBSERVATION_SHAPE[1:])
        self.cnn = nn.Sequential(_conv_block(self.observation_shape[0], c1), _conv_block(c1, c2))
        # 10x10 -> pool -> 5x5 -> pool -> 2x2
        side = OBSERVATION_SHAPE[1] // 2 // 2
        self.goal = nn.Sequential(nn.Linear(GOAL_VECTOR_SIZE, goal_embedding), nn.ReLU())
        self.merge = nn.Sequential(
            nn.Linear(c2 * side * side + goal_embedding, feature_dim), nn.ReLU()
        )

    def forward(self, observation: torch.Tensor, goal_vector: torch.Tensor) -> torch.Tensor:
        shape = self.observation_shape
        if observation.shape[-3:] != shape:
            raise ValueError(
                f"ObservationEncoder: observation must end in {shape}, got shape "
                f"{tuple(observation.shape)} (model.observation_channels must match the env's "
                "channels: 4, or 8 with env.heuristic_channels)"
            )
        lead = observation.shape[:-3]
        frames = observation.reshape(-1, *shape).to(torch.float32)
        conv = self.cnn(frames).flatten(1)
        goal = self.goal(goal_vector.reshape(-1, GOAL_VECTOR_SIZE).to(torch.float32))
        return self.merge(torch.cat([conv, goal], dim=-1)).reshape(*lead, -1)
