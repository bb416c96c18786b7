"""``planner="policy"``: a checkpoint as a decentralised planner (`cramp.policy.planner`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from cramp.experts.validation import validate
from cramp.instances import random_instance
from cramp.models import ModelConfig, build_policy
from cramp.policy import solve_with_policy
from cramp.training import checkpoint as ckpt
from cramp.training.config import TrainConfig, to_plain_dict

TINY = ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                   head_hidden=(16,))


@pytest.fixture()
def checkpoint(tiny_policy_checkpoint: Path) -> Path:
    return tiny_policy_checkpoint


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_solution_holds_the_executed_paths(checkpoint: Path, system: str) -> None:
    inst = random_instance(10, 0.1, 4, np.random.default_rng(1))
    sol = solve_with_policy(inst, checkpoint, collision_system=system, max_steps=20)
    assert sol.planner == "policy"
    assert sol.paths is not None and sol.paths.shape[1:] == (4, 2)
    assert 2 <= sol.paths.shape[0] <= 21
    np.testing.assert_array_equal(sol.paths[0], np.asarray(inst.starts))
    report = validate(inst, sol.paths, require_goals=False)
    assert report.ok, report
    assert sol.success == bool(np.all(sol.paths[-1] == np.asarray(inst.goals)))
    again = solve_with_policy(inst, checkpoint.parent.parent, collision_system=system,
                              max_steps=20)
    np.testing.assert_array_equal(again.paths, sol.paths)


def test_bad_arguments_are_named(checkpoint: Path) -> None:
    inst = random_instance(10, 0.1, 4, np.random.default_rng(1))
    with pytest.raises(ValueError, match="max_steps"):
        solve_with_policy(inst, checkpoint, max_steps=0)
    with pytest.raises(ValueError, match="collision_system"):
        solve_with_policy(inst, checkpoint, collision_system="hard")
    with pytest.raises(ckpt.CheckpointError, match="no such checkpoint"):
        solve_with_policy(inst, checkpoint.parent.parent / "missing")


def test_registered_with_cramp_solve(checkpoint: Path) -> None:
    import cramp

    inst = random_instance(10, 0.1, 4, np.random.default_rng(2))
    sol = cramp.solve(inst, planner="policy", checkpoint=checkpoint, max_steps=16)
    direct = solve_with_policy(inst, checkpoint, max_steps=16)
    assert sol.planner == "policy"
    np.testing.assert_array_equal(sol.paths, direct.paths)
    assert sol.success == direct.success
    assert sol.info["collisions_agent"] == direct.info["collisions_agent"]


def test_evaluation_provider_falls_back_past_a_corrupt_latest(tmp_path: Path) -> None:
    """`python -m cramp.evaluate checkpoint=<run dir>` loads like resume does: a truncated
    newest checkpoint is skipped for the previous valid one, never unpickled blindly."""
    from cramp.evaluation.checkpoint_policy import load_checkpoint_provider

    cfg = TrainConfig(model=TINY)
    modules = build_policy(TINY, 4)
    payload = {"config_yaml": yaml.safe_dump(to_plain_dict(cfg)),
               "model": modules.network.state_dict()}
    folder = tmp_path / "run" / "checkpoints"
    ckpt.save(folder, payload, frames=0, keep_last=3)
    newest = ckpt.save(folder, payload, frames=64, keep_last=3)
    newest.write_bytes(newest.read_bytes()[:100])  # truncate the newest (latest.pt links to it)
    with pytest.warns(RuntimeWarning, match="skipping checkpoint"):
        provider = load_checkpoint_provider(tmp_path / "run")
    policy, transforms = provider.build(4)
    assert policy is not None and transforms is not None
    with pytest.raises(ckpt.CheckpointError):
        load_checkpoint_provider(tmp_path / "empty")


def test_a_policy_trained_with_the_blocking_penalty_runs(tmp_path: Path) -> None:
    """The episodes of a trained policy switch blocking labels off, and with them the blocking
    penalty its training used (the env refuses the penalty without labels)."""
    cfg = TrainConfig(model=TINY)
    cfg.env.reward.blocking_enabled = True
    modules = build_policy(TINY, 4)
    payload = {"config_yaml": yaml.safe_dump(to_plain_dict(cfg)),
               "model": modules.network.state_dict()}
    path = ckpt.save(tmp_path / "checkpoints", payload, frames=0, keep_last=1)
    inst = random_instance(10, 0.1, 4, np.random.default_rng(4))
    sol = solve_with_policy(inst, path, max_steps=8)
    assert sol.paths.shape[1:] == (4, 2)
