"""The blocking penalty (Paper III-E: agents "face penalties for hindering others"; PRIMAL's
``BLOCKING_COST``): ``-reward.blocking`` to every agent whose blocking label is 1 after the step,
off unless ``reward.blocking_enabled``.

Maps are drawn as in docs/environment.md: ``.`` free, digits agents, letters goals (``a`` =
goal of agent 0, ...).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.envs.utils import check_env_specs

from cramp import Instance
from cramp.envs import EnvConfig, RewardConfig, make_env
from cramp.envs.config import REWARD_TERMS
from cramp.train import config_dir
from cramp.training.config import ConfigError, build_config


def step(env, td, actions):
    td["agents", "action"] = torch.tensor([actions], dtype=torch.int64)
    return env.step(td)["next"]


def per_agent(out, *key) -> list[float]:
    return out[("agents", *key)][0, :, 0].tolist()


def corridor_env(blocking_mode="all", system="priority", goal_of_0=(0, 3), **reward):
    """1 x 7 corridor, agent 1 at the left end wants the right end; agent 0 between them.

        1 . 0 a . . b      (agent 0 steps right onto ``goal_of_0``, agent 1 waits)
    """
    grid = np.zeros((1, 7), dtype=bool)
    instance = Instance(grid, [(0, 2), (0, 0)], [goal_of_0, (0, 6)])
    return make_env(instances=[instance], blocking=blocking_mode, collision_system=system,
                    reward=reward)


def test_the_term_is_appended_and_off_by_default():
    assert REWARD_TERMS == ("move", "collision", "stay", "team", "crowd", "blocking")
    weights = RewardConfig()
    assert weights.blocking_enabled is False
    assert weights.blocking == 1.0  # PRIMAL's BLOCKING_COST = -1, as a magnitude
    env = make_env(num_envs=2, num_agents=3, size=6, density=0.1, seed=0,
                   reward={"blocking_enabled": True})
    td = env.reset()
    assert td["agents", "reward_terms", "blocking"].shape == (2, 3, 1)
    assert (td["agents", "reward_terms", "blocking"] == 0).all()
    check_env_specs(env)


@pytest.mark.parametrize("system", ["priority", "soft"])
@pytest.mark.parametrize("mode", ["all", "on_goal"])
@pytest.mark.parametrize("magnitude", [1.0, 0.75])
def test_the_blocker_pays_in_a_corridor(system, mode, magnitude):
    # After the step:  1 . . 0/a . . b   agent 0 (on its goal) cuts agent 1 off from (0, 6).
    env = corridor_env(mode, system, blocking_enabled=True, blocking=magnitude)
    out = step(env, env.reset(), [4, 0])
    assert out["agents", "position"][0].tolist() == [[0, 3], [0, 0]]
    assert per_agent(out, "blocking") == [1.0, 0.0]
    # Only the blocker pays, exactly the magnitude, as its own term and in the total.
    assert per_agent(out, "reward_terms", "blocking") == [-magnitude, 0.0]
    assert per_agent(out, "reward_terms", "move") == pytest.approx([-0.3, 0.0])
    assert per_agent(out, "reward_terms", "stay") == [0.0, -0.5]
    assert per_agent(out, "reward") == pytest.approx([-0.3 - magnitude, -0.5])
    total = sum(out["agents", "reward_terms", name] for name in REWARD_TERMS)
    torch.testing.assert_close(out["agents", "reward"], total)
    # Agent 0 stays on its goal: still blocking, pays again (0 stay on goal + penalty).
    out = step(env, out.clone(), [0, 0])
    assert per_agent(out, "reward_terms", "blocking") == [-magnitude, 0.0]
    assert per_agent(out, "reward") == pytest.approx([-magnitude, -0.5])


def test_one_penalty_per_blocker_however_many_it_blocks():
    # 1 . . . 0/a . . b 2   agent 0 stays on its goal between agent 1 (wants (0, 7)) and
    #         c             agent 2 (wants (0, 1)): it cuts off both, and pays the penalty once
    # (PRIMAL's get_blocking_reward would pay -1 per blocked agent, -2 here).
    grid = np.zeros((1, 9), dtype=bool)
    instance = Instance(grid, [(0, 4), (0, 0), (0, 8)], [(0, 4), (0, 7), (0, 1)])
    env = make_env(instances=[instance], reward={"blocking_enabled": True})
    out = step(env, env.reset(), [0, 0, 0])
    assert per_agent(out, "blocking") == [1.0, 0.0, 0.0]
    assert per_agent(out, "reward_terms", "blocking") == [-1.0, 0.0, 0.0]
    assert per_agent(out, "reward") == pytest.approx([-1.0, -0.5, -0.5])


@pytest.mark.parametrize(("mode", "expected"), [("all", -1.0), ("on_goal", 0.0)])
def test_the_label_mode_decides_who_can_pay(mode, expected):
    # 1 . . 0 a . b   agent 0 steps to (0, 3), one short of its goal (0, 4), and cuts agent 1
    # off. "all" labels it (and it pays); "on_goal" (PRIMAL's) labels only agents on their goal.
    env = corridor_env(mode, goal_of_0=(0, 4), blocking_enabled=True)
    out = step(env, env.reset(), [4, 0])
    assert per_agent(out, "blocking") == [-expected, 0.0]
    assert per_agent(out, "reward_terms", "blocking") == [expected, 0.0]
    assert per_agent(out, "reward") == pytest.approx([-0.3 + expected, -0.5])


def test_nobody_blocks_nobody_pays():
    # 0 . a      open 3 x 3 map, both agents walk right along their own rows: a detour
    # . . .      around an agent is at most 2 steps, far below the threshold, and nobody stands
    # 1 . b      on another's goal, so no label and no penalty.
    grid = np.zeros((3, 3), dtype=bool)
    instance = Instance(grid, [(0, 0), (2, 0)], [(0, 2), (2, 2)])
    enabled = make_env(instances=[instance], reward={"blocking_enabled": True})
    plain = make_env(instances=[instance])
    actions = [[4, 0], [4, 4], [0, 4]]
    out_e, out_p = enabled.reset(), plain.reset()
    for joint in actions:
        out_e, out_p = step(enabled, out_e, joint).clone(), step(plain, out_p, joint).clone()
        assert per_agent(out_e, "blocking") == [0.0, 0.0]
        assert per_agent(out_e, "reward_terms", "blocking") == [0.0, 0.0]
        assert per_agent(out_e, "reward") == per_agent(out_p, "reward")
    assert out_e["terminated"].item()  # the episode ran to its end: team reward, no penalty
    assert per_agent(out_e, "reward_terms", "team") == [20.0, 20.0]


def rollout(env, steps: int, seed: int):
    """Every step's output of ``env`` under the same seeded random actions."""
    rng = np.random.default_rng(seed)
    td = env.reset()
    outs = []
    for _ in range(steps):
        actions = rng.integers(0, 5, size=td["agents", "position"].shape[:2])
        td["agents", "action"] = torch.as_tensor(actions, dtype=torch.int64)
        out = env.step_and_maybe_reset(td)
        outs.append(out[0]["next"].clone())
        td = out[1]
    return outs


def test_disabled_term_changes_nothing_and_enabled_adds_exactly_the_penalty():
    # 8 agents on crowded 8 x 8 maps, random actions: the same trajectories under every setting
    # (the penalty never changes the dynamics).
    def build(**reward):
        return make_env(num_envs=4, num_agents=8, size=8, density=0.3, seed=7, max_steps=12,
                        reward=reward)

    default = rollout(build(), 30, seed=1)
    disabled = rollout(build(blocking=5.0, blocking_enabled=False), 30, seed=1)
    enabled = rollout(build(blocking=0.5, blocking_enabled=True), 30, seed=1)
    labelled = 0.0
    for d, off, on in zip(default, disabled, enabled, strict=True):
        labels = d["agents", "blocking"]
        labelled += float(labels.sum())
        for key in d.keys(include_nested=True, leaves_only=True):
            # A disabled term, whatever its magnitude, is bit-identical to the default env.
            assert torch.equal(d[key], off[key]), key
            if key not in (("agents", "reward"), ("agents", "reward_terms", "blocking")):
                assert torch.equal(d[key], on[key]), key
        assert (off["agents", "reward_terms", "blocking"] == 0).all()
        torch.testing.assert_close(on["agents", "reward_terms", "blocking"], -0.5 * labels)
        torch.testing.assert_close(on["agents", "reward"], d["agents", "reward"] - 0.5 * labels)
    assert labelled > 0  # some agents were blocking, so the comparison above had teeth


def test_penalty_without_labels_is_a_config_problem():
    bad = EnvConfig(blocking="off", reward=RewardConfig(blocking_enabled=True))
    problems = bad.problems()
    assert len(problems) == 1
    assert "reward.blocking_enabled" in problems[0] and "blocking is 'off'" in problems[0]
    with pytest.raises(ValueError, match="reward.blocking_enabled"):
        bad.validate()
    with pytest.raises(ValueError, match="blocking is 'off'"):
        make_env(num_envs=1, blocking="off", reward={"blocking_enabled": True})
    for mode in ("all", "on_goal"):
        assert EnvConfig(blocking=mode, reward=RewardConfig(blocking_enabled=True)).problems() == []
    # Off, the labels' mode is free (the defaults' own case).
    assert EnvConfig(blocking="off").problems() == []
    # The magnitude is >= 0 (PRIMAL spells the cost -1; here the sign is the term's).
    assert any("reward.blocking is the penalty's magnitude" in p
               for p in EnvConfig(reward=RewardConfig(blocking=-1.0)).problems())
    assert any("blocking_enabled must be a bool" in p
               for p in EnvConfig(reward=RewardConfig(blocking_enabled="yes")).problems())


def _compose(*overrides: str):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def test_training_config_accepts_and_rejects_the_penalty():
    cfg = build_config(_compose("experiment=smoke", "env.reward.blocking_enabled=true",
                                "env.reward.blocking=0.5"))
    assert cfg.env.reward.blocking_enabled is True and cfg.env.reward.blocking == 0.5
    assert cfg.env.rules().reward.blocking_enabled is True
    assert build_config(_compose()).env.reward.blocking_enabled is False
    assert build_config(_compose("env=paper")).env.reward.blocking_enabled is False
    with pytest.raises(ConfigError) as info:
        build_config(_compose("env.reward.blocking_enabled=true", "env.blocking=off"))
    text = str(info.value)
    assert "env.reward.blocking_enabled" in text and "blocking is 'off'" in text
    with pytest.raises(ConfigError, match="env.reward.blocking"):
        build_config(_compose("env.reward.blocking=-1"))
