"""The CRAMP policy network as TensorDict modules (paper III-B, III-F, Fig. 3).

Interface (what the training pipeline uses)::

    from cramp.models import ModelConfig, model_preset, build_policy, policy_transforms

    cfg = model_preset("default")            # or "cramp" (paper sizes), "no_gnn", "cramp_no_gnn"
    env = TransformedEnv(make_env(...), policy_transforms(cfg, num_agents))  # InitTracker + primer
    m = build_policy(cfg, num_agents)        # -> CrampModules
    m.policy          # collection: writes ("agents","action"), ("agents","action_log_prob"),
                      #   ("next","agents","recurrent_state_h"/"_c"); nothing else is stored
    m.greedy_policy   # evaluation: argmax (masked per cfg.greedy_valid_only), deterministic
    m.critic          # trunk + value head -> ("agents","state_value"), for the value estimator
    m.trunk, m.actor, m.value_head, m.aux_heads   # the pieces cramp.objectives.CrampLoss needs
    m.network         # nn.ModuleDict holding every parameter once (state_dict, optimiser)

Inputs (under "agents", batch [*B, A]): observation uint8 [4,10,10] ([8,10,10] with
env.heuristic_channels), goal_vector [3], action_mask bool [5], neighbor_index/offset/mask;
root is_init [*B, 1] from InitTracker;
recurrent_state_h/_c [A, layers, hidden] from the primer. Outputs under "agents": logits [5],
state_value [1], valid_logits [5], block_logits [1], action, action_log_prob. Losses and value
estimators run the modules inside ``torchrl.modules.set_recurrent_mode(True)`` on [*B, T]
batches (time before agents, as collectors stack them). Build collectors with
``auto_register_policy_transforms=False``: the transforms above are the env's.
"""

from cramp.models.config import MODEL_PRESETS, ModelConfig, model_preset
from cramp.models.policy import CrampModules, build_policy
from cramp.models.recurrent import make_primer, policy_transforms

__all__ = [
    "MODEL_PRESETS",
    "CrampModules",
    "ModelConfig",
    "build_policy",
    "make_primer",
    "model_preset",
    "policy_transforms",
]
