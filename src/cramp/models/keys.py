"""TensorDict keys the policy reads and writes (docs/architecture.md, "TorchRL keys").

Env inputs live under the agent group ``"agents"`` with batch ``[*B, A]``; policy outputs sit
next to them. Intermediates (``features``, ``memory``, ``embedding``) exist only inside a forward
pass: the collection policy drops them through ``selected_out_keys``.
"""

from __future__ import annotations

# The group, `agent_key`, the env's keys (inputs and the action) and NUM_ACTIONS are the shared
# contract (`cramp.contracts`); re-exported here under their historical names.
from cramp.contracts import (
    ACTION,
    ACTION_MASK,
    BLOCKING,
    GOAL_VECTOR,
    GROUP,
    NEIGHBOR_INDEX,
    NEIGHBOR_MASK,
    NEIGHBOR_OFFSET,
    NUM_ACTIONS,
    OBSERVATION,
    agent_key,
)

__all__ = [
    "ACTION", "ACTION_LOG_PROB", "ACTION_MASK", "AGENT_IS_INIT", "BLOCKING", "BLOCK_LOGITS",
    "EMBEDDING", "FEATURES", "GOAL_VECTOR", "GOAL_VECTOR_SIZE", "GROUP", "IS_INIT", "LOGITS",
    "MEMORY", "NEIGHBOR_INDEX", "NEIGHBOR_MASK", "NEIGHBOR_OFFSET", "NUM_ACTIONS", "OBSERVATION",
    "OBSERVATION_SHAPE", "STATE_C", "STATE_H", "STATE_VALUE", "VALID_LOGITS", "agent_key",
]

IS_INIT = "is_init"  # bool [*B, 1] written by InitTracker at the root

# Recurrent state, carried by the collector through ("next", ...).
STATE_H = agent_key("recurrent_state_h")  # float32 [*B, A, layers, hidden]
STATE_C = agent_key("recurrent_state_c")
AGENT_IS_INIT = agent_key("is_init")  # root is_init broadcast to the agents

# Intermediates.
FEATURES = agent_key("features")  # CNN + goal features, the GNN node features
MEMORY = agent_key("memory")  # LSTM output
EMBEDDING = agent_key("embedding")  # output of the FC layers, input of every head

# Outputs.
LOGITS = agent_key("logits")
STATE_VALUE = agent_key("state_value")
VALID_LOGITS = agent_key("valid_logits")
BLOCK_LOGITS = agent_key("block_logits")
ACTION_LOG_PROB = agent_key("action_log_prob")

# The default (PRIMAL's) view; its channel count is ModelConfig.observation_channels (4 or 8).
OBSERVATION_SHAPE = (4, 10, 10)
GOAL_VECTOR_SIZE = 3
