"""The facts every layer shares, defined once: TensorDict key names, actions, collision systems.

This module sits at the bottom of the import graph (docs/architecture.md, "Layers"): it imports
nothing from cramp and only numpy from outside, so the envs, experts, models, objectives, policy,
training and evaluation all read these names from here instead of keeping their own copies.

Actions follow POGEMA's order: ``0 stay, 1 up (row-1), 2 down (row+1), 3 left (col-1),
4 right (col+1)``; coordinates are ``(row, col)`` with row 0 at the top.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ACTION",
    "ACTION_DELTAS",
    "ACTION_DELTA_TUPLES",
    "ACTION_MASK",
    "BLOCKING",
    "COLLISION_SYSTEMS",
    "DEMONSTRATION",
    "DOWN",
    "EPISODE_REWARD",
    "EXPERT_ACTION",
    "GOAL_VECTOR",
    "GROUP",
    "LEFT",
    "MOVE_DELTA_TUPLES",
    "NEIGHBOR_INDEX",
    "NEIGHBOR_MASK",
    "NEIGHBOR_OFFSET",
    "NUM_ACTIONS",
    "OBSERVATION",
    "PRIORITY",
    "REWARD",
    "RIGHT",
    "SOFT",
    "STAY",
    "UP",
    "agent_key",
]

# --- TensorDict keys -------------------------------------------------------------------------

GROUP = "agents"
"""The TorchRL group of per-agent data (batch ``[*B, A]``)."""


def agent_key(name: str) -> tuple[str, str]:
    """The nested key ``("agents", name)``."""
    return (GROUP, name)


# Written by the env (docs/architecture.md, "TorchRL keys").
OBSERVATION = agent_key("observation")  # uint8 [*B, A, C, 10, 10], C = 4 (8: cost-to-go)
GOAL_VECTOR = agent_key("goal_vector")  # float32 [*B, A, 3]
ACTION_MASK = agent_key("action_mask")  # bool [*B, A, 5]
NEIGHBOR_INDEX = agent_key("neighbor_index")  # int64 [*B, A, N], -1 = padding
NEIGHBOR_OFFSET = agent_key("neighbor_offset")  # int64 [*B, A, N, 2] (row, col) from the ego
NEIGHBOR_MASK = agent_key("neighbor_mask")  # bool [*B, A, N]
BLOCKING = agent_key("blocking")  # float32 [*B, A, 1] (label)
REWARD = agent_key("reward")  # float32 [*B, A, 1]
# Read by the env: the joint action.
ACTION = agent_key("action")  # int64 [*B, A]
# Written by the training transforms.
EPISODE_REWARD = agent_key("episode_reward")  # float32 [*B, A, 1], RewardSum of REWARD
EXPERT_ACTION = agent_key("expert_action")  # int64 [*B, A]: the demonstration's joint action
DEMONSTRATION = "demonstration"  # root bool [*B, 1]: the step belongs to a demonstration

# --- Actions ---------------------------------------------------------------------------------

STAY, UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3, 4
NUM_ACTIONS = 5

ACTION_DELTA_TUPLES: tuple[tuple[int, int], ...] = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))
"""``(d_row, d_col)`` per action, in action order (stay first)."""
MOVE_DELTA_TUPLES: tuple[tuple[int, int], ...] = ACTION_DELTA_TUPLES[1:]
"""``(d_row, d_col)`` of the four moves, actions 1..4."""

ACTION_DELTAS = np.array(ACTION_DELTA_TUPLES, dtype=np.int64)
"""``[5, 2]`` int64 (d_row, d_col) per action (read-only)."""
ACTION_DELTAS.setflags(write=False)

# --- Collision systems -----------------------------------------------------------------------

PRIORITY = 0
SOFT = 1
COLLISION_SYSTEMS: dict[str, int] = {"priority": PRIORITY, "soft": SOFT}
"""``collision_system=`` names and their kernel codes: ``priority`` (agents move one at a time in
index order; PRIMAL, PICO) and ``soft`` (POGEMA's simultaneous rule)."""
