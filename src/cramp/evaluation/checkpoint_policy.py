"""A `PolicyProvider` from a training checkpoint (``planner=policy checkpoint=...``).

The checkpoint (`cramp.training.checkpoint`) carries the resolved training config as YAML and
the network's ``state_dict`` under ``"model"``. For each agent count the provider builds the
CRAMP network (`cramp.models.build_policy`), loads the weights and returns its greedy module
with the env transforms it needs (`cramp.models.policy_transforms`). The env rules the policy
was trained with (field of view, neighbour count) come from the stored config; the protocol
fields (step cap, collision system) are the suite's.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from cramp.evaluation.policies import PolicyProvider

__all__ = ["load_checkpoint_provider"]


def load_checkpoint_provider(
    path: str | os.PathLike[str], device: str | torch.device = "cpu", name: str = "policy"
) -> PolicyProvider:
    """Load ``path`` (a checkpoint file, or a run / checkpoint folder: its newest valid
    checkpoint, falling back past a corrupt ``latest.pt`` as training's resume does).

    Resolution and loading are `cramp.training.policy_planner.load_policy`'s, shared with
    ``cramp.solve(planner="policy")``. Raises `cramp.training.checkpoint.CheckpointError`
    naming the file for a missing, corrupt or foreign checkpoint, and ``ValueError`` (a
    ``ConfigError``) when the stored config cannot be rebuilt.
    """
    from cramp.models import policy_transforms
    from cramp.training.policy_planner import load_policy

    # The network does not depend on the agent count; one agent is enough to read the config.
    cfg, _ = load_policy(path, 1)

    def build(num_agents: int) -> tuple[Any, Any]:
        _, modules = load_policy(path, num_agents)
        modules.network.to(device).eval()
        return modules.greedy_policy, policy_transforms(cfg.model, num_agents)

    return PolicyProvider(name=name, build=build, env_config=cfg.env.rules())
