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
from pathlib import Path
from typing import Any

import torch

from cramp.evaluation.policies import PolicyProvider

__all__ = ["load_checkpoint_provider"]


def load_checkpoint_provider(
    path: str | os.PathLike[str], device: str | torch.device = "cpu", name: str = "policy"
) -> PolicyProvider:
    """Load ``path`` (a checkpoint file, or a run / checkpoint folder: its ``latest.pt``).

    Raises `cramp.training.checkpoint.CheckpointError` naming the file for a corrupt or
    foreign file, and ``ValueError`` when the stored config cannot be rebuilt.
    """
    import yaml

    from cramp.models import build_policy, policy_transforms
    from cramp.training import checkpoint as ckpt
    from cramp.training.config import ConfigError, build_config

    target = Path(path)
    if target.is_dir():
        for candidate in (target / ckpt.LATEST_NAME, target / "checkpoints" / ckpt.LATEST_NAME):
            if candidate.is_file():
                target = candidate
                break
        else:
            raise FileNotFoundError(f"checkpoint folder {os.fspath(path)!r} has no latest.pt")
    payload = ckpt.load(target)
    try:
        cfg = build_config(yaml.safe_load(payload["config_yaml"]))
    except (ConfigError, KeyError) as error:
        raise ValueError(f"{target}: the stored training config is unusable: {error}") from error
    state = payload["model"]

    def build(num_agents: int) -> tuple[Any, Any]:
        modules = build_policy(cfg.model, num_agents)
        modules.network.load_state_dict(state)
        modules.network.to(device).eval()
        return modules.greedy_policy, policy_transforms(cfg.model, num_agents)

    return PolicyProvider(name=name, build=build, env_config=cfg.env.rules())
