"""Boosted curriculum (Paper III-G): formulas, level rules, boosting, state and sampler."""

from __future__ import annotations

import json
import math
import os
import pickle

import numpy as np
import pytest

from cramp.curriculum import (
    PRESETS,
    Curriculum,
    CurriculumConfig,
    CurriculumSampler,
    grow_patience,
    level_ranges,
    write_message,
)
from cramp.instances import random_instance

# Paper III-G, written out by hand: (sigma, (d_lo, d_hi), (s_lo, s_hi)).
PAPER_LEVELS = [
    (0, (0.0, 0.1), (10, 40)),
    (1, (0.05, 0.2), (15, 45)),
    (2, (0.1, 0.3), (20, 50)),
    (4, (0.2, 0.5), (30, 60)),  # d_lo reaches its cap 0.2
    (10, (0.2, 0.6), (40, 90)),  # d_hi and s_lo capped, s_hi still growing
    (16, (0.2, 0.6), (40, 120)),
    (30, (0.2, 0.6), (40, 120)),
]


def _tiny(**overrides):
    base = dict(
        num_agents=2, patience=4, reward_window=3, max_episodes_per_level=1000,
        buffer_size=3, resample_prob=0.5, poor_min_history=3, max_replays=2,
    )  # fmt: skip
    return CurriculumConfig.small(**{**base, **overrides})


def _instances(count, size=6, agents=2, seed=0):
    rng = np.random.default_rng(seed)
    return [random_instance(size, 0.1, agents, rng) for _ in range(count)]


# -- formulas ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("sigma", "density", "size"), PAPER_LEVELS)
def test_paper_ranges_match_the_formulas(sigma, density, size):
    (d_lo, d_hi), (s_lo, s_hi) = level_ranges(CurriculumConfig.paper(), sigma)
    assert d_lo == pytest.approx(density[0]) and d_hi == pytest.approx(density[1])
    assert (s_lo, s_hi) == size
    assert d_lo == pytest.approx(min(0.05 * sigma, 0.2))
    assert d_hi == pytest.approx(min(0.1 + 0.1 * sigma, 0.6))
    assert s_lo == min(10 + 5 * sigma, 40) and s_hi == min(40 + 5 * sigma, 120)


def test_curriculum_ranges_follow_its_level():
    cur = Curriculum(CurriculumConfig.paper(max_episodes_per_level=1))
    seen = {}
    for _ in range(11):
        seen[cur.level] = cur.ranges()
        cur.record_episode(0.0, True)
    for sigma, density, size in PAPER_LEVELS:
        if sigma in seen:
            assert seen[sigma][0] == pytest.approx(density) and seen[sigma][1] == size


def test_sample_params_cover_the_ranges_inclusively():
    cur = Curriculum(CurriculumConfig.paper())
    rng = np.random.default_rng(1)
    draws = [cur.sample_params(rng) for _ in range(4000)]
    sizes = {s for s, _ in draws}
    densities = np.array([d for _, d in draws])
    assert sizes == set(range(10, 41))
    assert densities.min() >= 0.0 and densities.max() < 0.1
    assert densities.mean() == pytest.approx(0.05, abs=0.003)


def test_fixed_kind_never_changes_level():
    cur = Curriculum(CurriculumConfig.fixed(max_episodes_per_level=2, patience=1, reward_window=1))
    for _ in range(20):
        assert not cur.record_episode(-1.0, False)
    assert cur.level == 0 and cur.ranges() == ((0.0, 0.3), (10, 40))


# -- level rules ---------------------------------------------------------------------------------
def test_level_rises_after_patience_episodes_without_improvement():
    cur = Curriculum(_tiny(patience=4, reward_window=3))
    # Episode 3 fills the window (best = 1.0); episodes 4..7 do not improve: rise at 7.
    risen = [cur.record_episode(1.0, True) for _ in range(7)]
    assert risen == [False] * 6 + [True]
    assert cur.level == 1 and cur.level_ups[-1]["reason"] == "stagnation"
    assert cur.level_ups[-1]["episode"] == 7
    assert cur.episodes_at_level == 0 and cur.best_mean_reward is None


def test_improvement_resets_stagnation_and_tolerance_is_strict():
    cur = Curriculum(
        _tiny(patience=3, reward_window=1, improvement_tolerance=0.5, poor_rule="failed")
    )
    for reward in (0.0, 0.4, 0.8):  # +0.4 is within the tolerance, +0.8 over the best 0.0 is not
        cur.record_episode(reward, True)
    assert cur.best_mean_reward == pytest.approx(0.8) and cur.stagnant_episodes == 0
    for step in range(1, 20):  # improving by 1.0 each episode: never stagnant
        assert not cur.record_episode(0.8 + step, True)
    assert cur.level == 0


def test_level_rises_at_the_episode_cap():
    cur = Curriculum(_tiny(max_episodes_per_level=5, reward_window=1, poor_rule="failed"))
    risen = [cur.record_episode(float(i), True) for i in range(5)]  # always improving
    assert risen == [False] * 4 + [True]
    assert cur.level_ups[-1]["reason"] == "episode_cap"


def test_patience_grows_by_ceil_of_one_and_a_half():
    cur = Curriculum(_tiny(patience=4, reward_window=1, poor_rule="failed"))
    patiences = [cur.patience]
    while cur.level < 4:
        cur.record_episode(0.0, True)
        patiences.append(cur.patience)
    assert sorted(set(patiences)) == [4, 6, 9, 14, 21]
    assert grow_patience(10, 1.1) == 11  # float noise does not add an episode
    assert grow_patience(7, 1.0) == 7


def test_max_level_stops_the_rise():
    cur = Curriculum(_tiny(max_episodes_per_level=2, max_level=2))
    for _ in range(20):
        cur.record_episode(0.0, True)
    assert cur.level == 2


# -- boosting ------------------------------------------------------------------------------------
def test_failed_episodes_fill_a_bounded_fifo_buffer():
    cur = Curriculum(_tiny(poor_rule="failed", buffer_size=3))
    insts = _instances(5)
    cur.record_episode(0.0, True, insts[0])
    assert cur.buffer == []
    for inst in insts:
        cur.record_episode(0.0, False, inst, boosted=False)
    assert cur.buffer == insts[2:]  # oldest two evicted
    assert cur.stats()["buffer_size"] == 3


def test_replays_leave_the_buffer_when_solved_or_after_max_replays():
    cur = Curriculum(_tiny(poor_rule="failed", max_replays=2))
    a, b = _instances(2)
    cur.record_episode(0.0, False, a)
    cur.record_episode(0.0, False, b)
    cur.record_episode(0.0, True, a)  # recognised as a replay by content; solved: removed
    assert cur.buffer == [b]
    cur.record_episode(0.0, False, b)
    assert cur.buffer == [b]
    cur.record_episode(0.0, False, b)  # second failed replay = max_replays
    assert cur.buffer == []
    stats = cur.stats()
    assert stats["boosted_share"] == pytest.approx(3 / 5)
    assert stats["boosted_success"] == pytest.approx(1 / 3)


def test_low_reward_rule_uses_mean_minus_k_std_of_the_level_history():
    cur = Curriculum(_tiny(poor_rule="low_reward", poor_reward_k=1.0, poor_min_history=4,
                           reward_window=8, buffer_size=8))  # fmt: skip
    low, fine, early = _instances(3)
    cur.record_episode(-10.0, False, early)  # history too short: not poor despite failing
    for reward in (0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0):
        cur.record_episode(reward, True)
    history = np.array([-10.0, 0, 1, 0, 1, 0, 1, 0])
    threshold = history.mean() - history.std()
    cur.record_episode(threshold + 0.01, False, fine)
    cur.record_episode(threshold - 0.01 - 0.3, True, low)  # threshold moved after `fine`
    assert cur.buffer == [low]


def test_stats_without_boosted_episodes():
    stats = Curriculum(_tiny()).stats()
    assert stats["boosted_share"] == 0.0 and math.isnan(stats["boosted_success"])
    assert set(stats) >= {"level", "buffer_size", "boosted_share", "boosted_success",
                          "episodes_at_level", "patience"}  # fmt: skip


def test_sampler_replays_with_resample_prob():
    cur = Curriculum(_tiny(poor_rule="failed", resample_prob=0.3))
    for inst in _instances(3):
        cur.record_episode(0.0, False, inst)
    sampler = CurriculumSampler(cur, num_agents=2)
    rng = np.random.default_rng(7)
    draws = 3000
    replayed = []
    for _ in range(draws):
        inst = sampler.sample(0, rng)
        replayed.append(sampler.last_draw[0] is not None)
        assert (inst in cur.buffer) == replayed[-1]
    # Binomial(3000, 0.3): standard deviation 0.0084; 0.03 is 3.6 of them.
    assert np.mean(replayed) == pytest.approx(0.3, abs=0.03)


def test_sampler_fresh_draws_follow_the_ranges_and_team_size():
    cur = Curriculum(_tiny(resample_prob=0.0))
    sampler = CurriculumSampler(cur, num_agents=2)
    rng = np.random.default_rng(3)
    shapes = set()
    for _ in range(300):
        inst = sampler.sample(1, rng)
        assert inst.num_agents == 2 and inst.height == inst.width
        assert 8 <= inst.height <= 12 and inst.obstacle_density <= 0.1 + 1e-9
        shapes.add(inst.height)
    assert shapes == set(range(8, 13))
    with pytest.raises(ValueError, match="outside the curriculum's num_agents range"):
        CurriculumSampler(cur, num_agents=3)


def test_per_batch_size_shares_one_size_per_round():
    cur = Curriculum(_tiny(resample_prob=0.0))
    sampler = CurriculumSampler(cur, num_agents=2, per_batch_size=True, seed=5)
    rng = np.random.default_rng(0)
    sizes_by_round = []
    for round_ in range(12):
        sampler.update_from(cur, round=round_)
        sizes = {sampler.sample(env, rng).height for env in range(6)}
        assert len(sizes) == 1
        sizes_by_round.append(sizes.pop())
    assert len(set(sizes_by_round)) > 1 and all(8 <= s <= 12 for s in sizes_by_round)


def test_sampler_pickles_as_plain_message():
    cur = Curriculum(_tiny(poor_rule="failed"))
    for inst in _instances(2):
        cur.record_episode(0.0, False, inst)
    sampler = CurriculumSampler(cur, num_agents=2, seed=3)
    clone = pickle.loads(pickle.dumps(sampler))
    assert clone.message() == sampler.message() == cur.sampler_message()
    json.dumps(sampler.__getstate__())  # plain types only
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    for _ in range(50):
        assert sampler.sample(0, a) == clone.sample(0, b)
    assert sampler.last_draw == clone.last_draw


def test_sampler_follows_a_message_file(tmp_path):
    cur = Curriculum(_tiny(max_episodes_per_level=1, resample_prob=0.0))
    path = tmp_path / "curriculum.json"
    sampler = CurriculumSampler(cur, num_agents=2, message_path=path)
    rng = np.random.default_rng(0)
    sampler.sample(0, rng)  # no file yet: keeps the constructor's message
    assert sampler.level == 0
    for _ in range(4):
        cur.record_episode(0.0, True)
    write_message(path, cur.sampler_message())
    clone = pickle.loads(pickle.dumps(sampler))
    assert 12 <= clone.sample(0, rng).height <= 20 and clone.level == 4
    assert 12 <= sampler.sample(0, rng).height <= 20 and sampler.level == 4
    assert [p for p in os.listdir(tmp_path) if p.startswith(".curriculum-")] == []


def test_sampler_implements_the_env_protocol():
    from cramp.envs.samplers import InstanceSampler

    assert isinstance(CurriculumSampler(Curriculum(_tiny()), num_agents=2), InstanceSampler)


# -- state ---------------------------------------------------------------------------------------
def _drive(cur, steps, seed):
    """Deterministic episodes: reward, success and instance from ``seed``."""
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(steps):
        size, density = cur.sample_params(rng)
        inst = cur.buffer[0] if cur.buffer and rng.random() < 0.3 else None
        if inst is None:
            inst = random_instance(6, min(density, 0.2), 2, rng)
        risen = cur.record_episode(float(rng.normal()), bool(rng.random() < 0.5), inst)
        trace.append((size, density, risen, cur.level, len(cur.buffer)))
    return trace


def test_state_dict_round_trip_continues_identically():
    config = _tiny(max_episodes_per_level=40, reward_window=5, patience=6)
    cur = Curriculum(config)
    _drive(cur, 120, seed=1)
    assert cur.level > 0 and cur.buffer
    saved = json.loads(json.dumps(cur.state_dict()))
    restored = Curriculum(config)
    restored.load_state_dict(saved)
    assert restored.state_dict() == cur.state_dict()
    assert _drive(restored, 150, seed=2) == _drive(cur, 150, seed=2)
    assert restored.state_dict() == cur.state_dict()
    assert restored.stats() == pytest.approx(cur.stats(), nan_ok=True)


def test_load_state_dict_checks_config_and_keys():
    cur = Curriculum(_tiny())
    state = cur.state_dict()
    other = Curriculum(_tiny(patience=9))
    with pytest.raises(ValueError, match="patience: saved 4 vs 9"):
        other.load_state_dict(state)
    other.load_state_dict(state, strict=False)
    assert other.patience == 4 and other.config.patience == 9
    with pytest.raises(ValueError, match="lacks key"):
        cur.load_state_dict({"level": 1})


# -- config --------------------------------------------------------------------------------------
def test_validation_reports_every_error_at_once():
    bad = CurriculumConfig(kind="staged", patience=0, patience_growth=0.5, resample_prob=1.5,
                           num_agents=(4, 2), density_hi_max=1.2)  # fmt: skip
    with pytest.raises(ValueError) as info:
        bad.validate()
    message = str(info.value)
    for field in ("kind", "patience must", "patience_growth", "resample_prob", "num_agents",
                  "density_hi_max"):  # fmt: skip
        assert field in message


def test_validation_rejects_a_level_that_cannot_hold_the_team():
    with pytest.raises(ValueError, match=r"level 0: a 10x10 map at density 0.1 has 90 free"):
        CurriculumConfig.paper(num_agents=46)
    CurriculumConfig.paper(num_agents=45)
    with pytest.raises(ValueError, match="fixed ranges"):
        CurriculumConfig.fixed(fixed_size_range=(4, 8), fixed_density_range=(0.0, 0.5),
                               num_agents=8)  # fmt: skip


def test_from_dict_accepts_yaml_lists_and_rejects_unknown_keys():
    config = CurriculumConfig.from_dict({"kind": "fixed", "fixed_size_range": [12, 16],
                                         "num_agents": [2, 4]})  # fmt: skip
    assert config.fixed_size_range == (12, 16) and config.agent_range == (2, 4)
    assert CurriculumConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown curriculum field"):
        CurriculumConfig.from_dict({"patiense": 3})
    with pytest.raises(ValueError, match=r"poor_min_history \(30\) must be <= reward_window"):
        CurriculumConfig.small(poor_min_history=30)
    CurriculumConfig.small(poor_min_history=30, poor_rule="failed")


def test_presets_are_valid_and_distinct():
    configs = {name: make() for name, make in PRESETS.items()}
    assert configs["paper"] == configs["boosted"] == CurriculumConfig()
    assert configs["small"].ranges(0) == ((0.0, 0.1), (8, 12))
    assert configs["small"].ranges(10) == ((0.1, 0.3), (12, 20))
    assert configs["fixed"].kind == "fixed" and not configs["fixed"].boosting


def test_sample_num_agents_range():
    cur = Curriculum(CurriculumConfig.small(num_agents=(2, 5)))
    rng = np.random.default_rng(0)
    assert {cur.sample_num_agents(rng) for _ in range(200)} == {2, 3, 4, 5}


@pytest.mark.slow  # imports torch/torchrl and builds the env: about 3 s on the shared CPU
def test_make_env_pads_mixed_sizes_in_one_batch():
    from cramp.envs import make_env

    cur = Curriculum(CurriculumConfig.small(num_agents=2))
    env = make_env(num_envs=6, sampler=CurriculumSampler(cur, num_agents=2), seed=0)
    env.reset()
    heights = env.world.heights.tolist()
    assert len(set(heights)) > 1 and all(8 <= h <= 12 for h in heights)
    assert env.world.obstacles.shape[1:] == (max(heights), max(env.world.widths.tolist()))
    assert env.rollout(3, break_when_any_done=False).batch_size == (6, 3)
