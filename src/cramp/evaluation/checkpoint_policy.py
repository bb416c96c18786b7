"""A `PolicyProvider` from a checkpoint (``planner=policy checkpoint=... decode=... shield=...``).

The checkpoint carries the config it was trained with as YAML and the network's ``state_dict``
under ``"model"``. For each agent count the provider builds the CRAMP network
(`cramp.policy.load_policy`), and returns it as an acting module under the chosen execution
(`cramp.policy.acting_policy`) with the env transforms it needs
(`cramp.models.policy_transforms`). The env rules the policy was trained with (field of view,
neighbour count) come from the stored config; the protocol fields (step cap, collision system)
are the suite's.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from cramp.evaluation.policies import PolicyProvider
from cramp.models import policy_transforms
from cramp.policy import Execution, acting_policy, check_guidance, load_policy

__all__ = ["load_checkpoint_provider"]


def load_checkpoint_provider(
    path: str | os.PathLike[str] | None,
    device: str | torch.device = "cpu",
    name: str = "policy",
    execution: Execution | None = None,
) -> PolicyProvider:
    """Load ``path`` (a checkpoint file, or a run / checkpoint folder: its newest valid
    checkpoint, falling back past a corrupt ``latest.pt`` as training's resume does; None: the
    shipped policy), to act under ``execution`` (default: the pure greedy policy).

    Raises `cramp.policy.CheckpointError` naming the file for a missing, corrupt or foreign
    checkpoint, and ``ValueError`` when the stored config cannot be rebuilt.
    """
    execution = (execution or Execution()).validate()
    # The network does not depend on the agent count; one agent is enough to read the config.
    stored, _ = load_policy(path, 1)
    check_guidance(execution, stored.env.heuristic_channels, str(path or "the shipped policy"))

    def build(num_agents: int) -> tuple[Any, Any]:
        _, modules = load_policy(path, num_agents)
        modules.network.to(device).eval()
        policy = acting_policy(modules, execution, stored.env.fov)
        return policy, policy_transforms(stored.model, num_agents)

    return PolicyProvider(name=name, build=build, env_config=stored.env, execution=execution)
