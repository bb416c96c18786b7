"""Shared test settings."""

import os

# One thread per process: the env and small models are slower with OpenMP spinning on 2 cores,
# and xdist already runs one process per core.
os.environ.setdefault("OMP_NUM_THREADS", "1")

try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass

import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=50, deadline=None)
settings.register_profile("dev", max_examples=100, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


@pytest.fixture()
def tiny_policy_checkpoint(tmp_path):
    """A training checkpoint of an untrained tiny CRAMP network (4 agents, default env rules)."""
    import yaml

    from cramp.models import ModelConfig, build_policy
    from cramp.training import checkpoint as ckpt
    from cramp.training.config import TrainConfig, to_plain_dict

    model = ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                        head_hidden=(16,))
    modules = build_policy(model, 4)
    payload = {"config_yaml": yaml.safe_dump(to_plain_dict(TrainConfig(model=model))),
               "model": modules.network.state_dict()}
    return ckpt.save(tmp_path / "checkpoints", payload, frames=0, keep_last=1)
