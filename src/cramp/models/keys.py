"""TensorDict keys the policy reads and writes (docs/architecture.md, "TorchRL keys").

Env inputs live under the agent group ``"agents"`` with batch ``[*B, A]``; policy outputs sit
next to them. Intermediates (``features``, ``memory``, ``embedding``) exist only inside a forward
pass: the collection policy drops them through ``selected_out_keys``.
"""

from __future__ import annotations

GROUP = "agents"


def agent_key(name: str) -> tuple[str, str]:
    """The nested key ``("agents", name)``."""
    return (GROUP, name)


# Env inputs.
OBSERVATION = agent_key("observation")  # uint8 [*B, A, C, 10, 10], C = 4 (8: cost-to-go)
GOAL_VECTOR = agent_key("goal_vector")  # float32 [*B, A, 3]
ACTION_MASK = agent_key("action_mask")  # bool [*B, A, 5]
NEIGHBOR_INDEX = agent_key("neighbor_index")  # int64 [*B, A, N], -1 = padding
NEIGHBOR_OFFSET = agent_key("neighbor_offset")  # int64 [*B, A, N, 2] (row, col) from the ego
NEIGHBOR_MASK = agent_key("neighbor_mask")  # bool [*B, A, N]
BLOCKING = agent_key("blocking")  # float32 [*B, A, 1] (label)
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
ACTION = agent_key("action")
ACTION_LOG_PROB = agent_key("action_log_prob")

NUM_ACTIONS = 5
# The default (PRIMAL's) view; its channel count is ModelConfig.observation_channels (4 or 8).
OBSERVATION_SHAPE = (4, 10, 10)
GOAL_VECTOR_SIZE = 3
