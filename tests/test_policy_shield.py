"""Executing a policy through the CS-PIBT shield (`cramp.policy.rollout`): shielded episodes
collide never, under both collision systems; a stand-in policy whose logits rank moves by BFS
distance, run through ``shield="pibt"``, *is* the no-learning ``planner="pibt"``; seeded
sampling gives the same paths for the same seed through ``cramp.solve``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential

import cramp
from cramp.distances import bfs_distance_maps
from cramp.envs.rules import ACTION_DELTAS
from cramp.experts import pibt_planner
from cramp.instances import random_instance
from cramp.models import ModelConfig
from cramp.models import keys as K
from cramp.policy import ACTION_ORDER, ActionDecoder, Execution, episode_env, run_episodes

TINY = ModelConfig(conv_channels=(4, 8), feature_dim=16, lstm_hidden=16, gnn_dims=(8,),
                   head_hidden=(16,))


class _RandomLogits(TensorDictModuleBase):
    """Random logits for every agent: a policy whose ranking collides often when unshielded."""

    in_keys = [K.ACTION_MASK]
    out_keys = [K.LOGITS]

    def __init__(self, seed: int) -> None:
        super().__init__()
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, td):
        mask = td.get(K.ACTION_MASK)
        td.set(K.LOGITS, torch.randn(mask.shape, generator=self.generator))
        return td


class _BFSLogits(TensorDictModuleBase):
    """Logits = minus the BFS distance to the goal of the cell each action leads to (blocked
    moves last), ties broken by the same seeded draws as `bfs_preferences`: a policy whose
    ranking is exactly PIBT's greedy preference."""

    in_keys = [K.agent_key("position")]
    out_keys = [K.LOGITS]

    def __init__(self, instance, seed: int) -> None:
        super().__init__()
        self.maps = bfs_distance_maps(instance.grid, np.asarray(instance.goals))[None]
        self.rng = np.random.default_rng(seed)

    def forward(self, td):
        positions = td.get(K.agent_key("position")).numpy()
        _, num_agents, height, width = self.maps.shape
        targets = positions[:, :, None, :] + ACTION_DELTAS[None, None]
        rows, cols = targets[..., 0], targets[..., 1]
        inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
        d = self.maps[0, np.arange(num_agents)[None, :, None], rows.clip(0, height - 1),
                      cols.clip(0, width - 1)]
        keys = np.where(~inside | (d < 0), float(height * width + 1), d.astype(np.float64))
        keys = keys + self.rng.random(keys.shape)
        td.set(K.LOGITS, torch.as_tensor(-keys, dtype=torch.float32))
        return td


def _decoded(scorer: TensorDictModuleBase, execution: Execution) -> TensorDictSequential:
    decoder = TensorDictModule(ActionDecoder(execution, fov=10),
                               in_keys=[K.LOGITS, K.ACTION_MASK, K.OBSERVATION],
                               out_keys=[K.ACTION, ACTION_ORDER])
    return TensorDictSequential(scorer, decoder)


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_shielded_episodes_never_collide(system: str) -> None:
    rng = np.random.default_rng(7)
    instances = [random_instance(12, d, a, rng) for d in (0.0, 0.2, 0.3) for a in (4, 12, 24)
                 for _ in range(3)]
    by_count: dict[int, list] = {}
    for inst in instances:
        by_count.setdefault(inst.num_agents, []).append(inst)
    total_unshielded = 0
    for seed, group in enumerate(by_count.values()):
        policy = _decoded(_RandomLogits(seed), Execution(mask="none"))
        env = episode_env(group, None, system, 40)
        shielded = run_episodes(env, policy, 40, shield=True)
        assert shielded.collisions.sum() == 0, shielded.collisions
        unshielded = run_episodes(episode_env(group, None, system, 40),
                                  _decoded(_RandomLogits(seed), Execution(mask="none")), 40)
        total_unshielded += int(unshielded.collisions.sum())
        # The shield changes moves, it does not freeze the agents.
        assert shielded.moves.sum() > 0
    assert total_unshielded > 0  # the stand-in collides without the shield: the test can fail


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_the_shield_over_bfs_logits_is_the_pibt_planner(system: str) -> None:
    rng = np.random.default_rng(11)
    for index in range(6):
        inst = random_instance(16, 0.2, 10 + 4 * (index % 3), rng)
        seed = 100 + index
        paths, info = pibt_planner.plan(inst, time_limit=60.0, collision_system=system,
                                        max_steps=128, seed=seed)
        env = episode_env([inst], None, system, 128)
        ranking = _decoded(_BFSLogits(inst, seed), Execution(decode="greedy", mask="none"))
        result = run_episodes(env, ranking, 128, shield=True)
        steps = int(result.steps[0])
        np.testing.assert_array_equal(result.paths[: steps + 1, 0], paths)
        assert bool(result.success[0]) == info["success"]
        assert result.collisions.sum() == 0


@pytest.fixture()
def checkpoint(tiny_policy_checkpoint: Path) -> Path:
    return tiny_policy_checkpoint


def test_solve_with_shield_and_sampling_is_seeded_and_collision_free(checkpoint: Path) -> None:
    inst = random_instance(12, 0.2, 8, np.random.default_rng(3))
    runs = {}
    for seed in (0, 0, 1):
        sol = cramp.solve(inst, planner="policy", checkpoint=checkpoint, decode="sample",
                          temperature=1.0, mask="walls", shield="pibt", seed=seed, max_steps=48)
        assert sol.info["collisions_agent"] + sol.info["collisions_obstacle"] == 0
        assert sol.info["collisions_bounds"] == 0
        assert cramp.validate(inst, sol.paths, require_goals=False).ok
        runs.setdefault(seed, []).append(sol.paths)
    np.testing.assert_array_equal(runs[0][0], runs[0][1])
    assert not np.array_equal(runs[0][0], runs[1][0])
    pure = cramp.solve(inst, planner="policy", checkpoint=checkpoint, decode="sample", seed=5,
                       max_steps=48)
    again = cramp.solve(inst, planner="policy", checkpoint=checkpoint, decode="sample", seed=5,
                        max_steps=48)
    np.testing.assert_array_equal(pure.paths, again.paths)
    assert pure.info["execution"] == "sample(T=1)/valid"


def test_pibt_planner_through_cramp_solve_validates() -> None:
    rng = np.random.default_rng(5)
    for _ in range(5):
        inst = random_instance(20, 0.2, 16, rng)
        sol = cramp.solve(inst, planner="pibt", max_steps=256)
        assert cramp.validate(inst, sol.paths, require_goals=False).ok
        assert sol.info["collisions_agent"] == 0
        assert sol.success == bool(np.array_equal(sol.paths[-1], np.asarray(inst.goals)))
    with pytest.raises(ValueError, match="collision_system"):
        cramp.solve(inst, planner="pibt", collision_system="hard")
    with pytest.raises(ValueError, match="max_steps"):
        cramp.solve(inst, planner="pibt", max_steps=0)
