"""Tests of the no-learning PIBT planner (cramp.experts.pibt_planner)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

import cramp
from cramp.evaluation.config import STEPWISE_PLANNERS
from cramp.evaluation.tables import row_kind
from cramp.experts.pibt_planner import plan
from cramp.experts.solution import path_metrics
from cramp.experts.validation import validate
from cramp.instances import load_pico_set, random_instance

SYSTEMS = ("priority", "soft")


def _instance(rows: list[str], starts: list[tuple[int, int]], goals: list[tuple[int, int]]):
    grid = np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)
    return SimpleNamespace(
        grid=grid,
        starts=np.array(starts, dtype=np.int64).reshape(-1, 2),
        goals=np.array(goals, dtype=np.int64).reshape(-1, 2),
    )


def _check_info(instance, paths, info) -> None:
    assert paths.dtype == np.int64
    assert paths.shape == (info["steps"] + 1, len(instance.starts), 2)
    np.testing.assert_array_equal(paths[0], instance.starts)
    assert info["collisions_agent"] == 0
    assert info["collisions_obstacle"] == 0
    assert info["collisions_bounds"] == 0
    # Every non-stay action succeeded, so the moves are exactly the position changes.
    assert info["moves"] == int(np.any(paths[1:] != paths[:-1], axis=2).sum())
    report = validate(instance, paths, require_goals=info["success"])
    assert report.ok, str(report)
    assert info["success"] == bool(np.array_equal(paths[-1], instance.goals))


@pytest.mark.parametrize("system", SYSTEMS)
def test_easy_random_instances_are_solved_and_valid(system: str) -> None:
    for seed in range(15):
        instance = random_instance(12, 0.1, 6, rng=np.random.default_rng(seed))
        paths, info = plan(instance, time_limit=10.0, collision_system=system)
        _check_info(instance, paths, info)
        assert info["success"], f"seed {seed}: {info}"
        assert info["status"] == "solved"
        assert info["collision_system"] == system
        # Solved at the first step where everyone is on their goal, not later.
        assert not np.array_equal(paths[-2], instance.goals)


@pytest.mark.parametrize("system", SYSTEMS)
def test_pico_sets_give_valid_paths(system: str) -> None:
    solved = 0
    for instance in load_pico_set("8_agents_20_size_0_density")[:10]:
        paths, info = plan(instance, time_limit=10.0, collision_system=system)
        _check_info(instance, paths, info)
        solved += info["success"]
    assert solved == 10
    # Crowded maps: failures are allowed, collisions and invalid paths are not.
    for instance in load_pico_set("64_agents_20_size_0.3_density")[:5]:
        paths, info = plan(instance, time_limit=10.0, collision_system=system, max_steps=64)
        _check_info(instance, paths, info)
        if not info["success"]:
            assert info["status"] == "max_steps" and info["steps"] == 64


def test_train_costs_a_step_more_under_priority() -> None:
    # Agent 1 leads agent 0 down a corridor. Under soft both move at once; under priority agent
    # 0 acts first and finds agent 1's cell still held, so it waits one step.
    instance = _instance(["...."], [(0, 0), (0, 1)], [(0, 2), (0, 3)])
    soft_paths, soft_info = plan(instance, time_limit=5.0, collision_system="soft")
    priority_paths, priority_info = plan(instance, time_limit=5.0, collision_system="priority")
    assert soft_info["success"] and priority_info["success"]
    assert path_metrics(soft_paths, instance.goals)["makespan"] == 2
    assert path_metrics(priority_paths, instance.goals)["makespan"] == 3
    np.testing.assert_array_equal(priority_paths[1], [[0, 0], [0, 2]])


def test_same_seed_same_paths_and_seeds_matter() -> None:
    instances = load_pico_set("32_agents_20_size_0.2_density")[:6]
    differs = False
    for instance in instances:
        first, first_info = plan(instance, time_limit=10.0, seed=3)
        second, second_info = plan(instance, time_limit=10.0, seed=3)
        np.testing.assert_array_equal(first, second)
        assert {k: v for k, v in first_info.items() if k != "runtime_s"} == {
            k: v for k, v in second_info.items() if k != "runtime_s"
        }
        other, _ = plan(instance, time_limit=10.0, seed=4)
        differs |= first.shape != other.shape or not np.array_equal(first, other)
    assert differs  # ties are drawn from the seed


def test_agents_already_on_goals() -> None:
    instance = _instance(["...", "..."], [(0, 0), (1, 2)], [(0, 0), (1, 2)])
    paths, info = plan(instance, time_limit=1.0)
    assert paths.shape == (1, 2, 2)
    assert info["success"] and info["steps"] == 0 and info["moves"] == 0


def test_max_steps_stops_the_run() -> None:
    instance = _instance(["......"], [(0, 0)], [(0, 5)])
    paths, info = plan(instance, time_limit=1.0, max_steps=3)
    assert paths.shape == (4, 1, 2)
    assert not info["success"] and info["status"] == "max_steps" and info["steps"] == 3
    np.testing.assert_array_equal(paths[-1], [[0, 3]])


def test_time_limit_is_honoured() -> None:
    # PIBT without search never solves this crowded instance (agents circle): only the clock
    # can stop it.
    instance = load_pico_set("64_agents_20_size_0.3_density")[0]
    # 0.3 s: under load a 0.05 s limit could pass before the first step (steps 0). The first
    # call compiles the kernels before its clock starts; this test times from outside, so it
    # compiles them first.
    plan(instance, time_limit=0.3, max_steps=1)
    began = time.perf_counter()
    paths, info = plan(instance, time_limit=0.3, max_steps=1_000_000)
    elapsed = time.perf_counter() - began
    assert info["status"] == "timeout" and not info["success"]
    assert 0 < info["steps"] < 1_000_000
    assert paths.shape[0] == info["steps"] + 1
    assert elapsed < 0.3 + 0.25
    report = validate(instance, paths, require_goals=False)
    assert report.ok, str(report)


def test_unreachable_goal_is_reported_not_run() -> None:
    instance = _instance(["..#.."], [(0, 0)], [(0, 4)])
    paths, info = plan(instance, time_limit=1.0)
    assert not info["success"] and info["status"] == "unreachable"
    np.testing.assert_array_equal(paths, [[[0, 0]]])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"collision_system": "hard"}, "collision_system"),
        ({"collision_system": None}, "collision_system"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_steps": 2.5}, "max_steps"),
        ({"max_steps": True}, "max_steps"),
        ({"time_limit": 0}, "time_limit"),
        ({"time_limit": float("nan")}, "time_limit"),
        ({"time_limit": "1"}, "time_limit"),
        ({"seed": 1.5}, "seed"),
        ({"swap": 1}, "swap"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs: dict, name: str) -> None:
    instance = _instance(["..."], [(0, 0)], [(0, 2)])
    arguments = {"time_limit": 1.0, **kwargs}
    with pytest.raises(ValueError, match=name):
        plan(instance, **arguments)


def test_bad_instance_raises_value_error() -> None:
    with pytest.raises(ValueError, match="instance"):
        plan(object(), time_limit=1.0)
    with pytest.raises(ValueError, match="instance"):
        plan(_instance([".#."], [(0, 1)], [(0, 0)]), time_limit=1.0)
    with pytest.raises(ValueError, match="instance"):
        plan(_instance(["..."], [(0, 0), (0, 0)], [(0, 1), (0, 2)]), time_limit=1.0)


@pytest.mark.parametrize("system", ["priority", "soft"])
def test_swap_planner_is_registered_and_passes_head_on_agents(system: str) -> None:
    assert "pibt_swap" in STEPWISE_PLANNERS and row_kind("pibt_swap") == "no learning"
    # A corridor with one side pocket: plain PIBT never lets the two pass, swap does.
    instance = _instance(["###.###", "......."], [(1, 0), (1, 6)], [(1, 6), (1, 0)])
    plain = cramp.solve(instance, planner="pibt", collision_system=system, max_steps=64)
    swapped = cramp.solve(instance, planner="pibt_swap", collision_system=system, max_steps=64)
    also = cramp.solve(instance, planner="pibt", swap=True, collision_system=system,
                       max_steps=64)
    assert not plain.success and swapped.success and also.success
    with pytest.raises(ValueError, match="swap"):
        cramp.solve(instance, planner="pibt_swap", swap=False)
    assert validate(instance, swapped.paths).ok
    assert swapped.info["collisions_agent"] == 0
