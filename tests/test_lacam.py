"""Tests of the LaCAM planner (cramp.experts.lacam) and its PIBT generator (cramp.experts.pibt)."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cramp.experts.lacam import plan
from cramp.experts.validation import validate
from cramp.instances import load_pico_set, random_instance


def _instance(rows: list[str], starts: list[tuple[int, int]], goals: list[tuple[int, int]]):
    """A map from text ('#' obstacle, '.' free) with the given (row, col) starts and goals."""
    grid = np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)
    return SimpleNamespace(
        grid=grid,
        starts=np.array(starts, dtype=np.int64).reshape(-1, 2),
        goals=np.array(goals, dtype=np.int64).reshape(-1, 2),
    )


def _assert_valid(instance, paths) -> None:
    report = validate(instance, paths)
    assert report.ok, str(report)
    assert paths.dtype == np.int64


def _solvable(instance) -> bool:
    """Breadth-first search over joint configurations (vertex and swap conflicts forbidden,
    following and rotations allowed): the ground truth for tiny instances."""
    grid = np.asarray(instance.grid)
    height, width = grid.shape

    def options(cell):
        row, col = cell
        out = [cell]
        for d_row, d_col in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            r, c = row + d_row, col + d_col
            if 0 <= r < height and 0 <= c < width and not grid[r, c]:
                out.append((r, c))
        return out

    start = tuple(map(tuple, instance.starts.tolist()))
    goal = tuple(map(tuple, instance.goals.tolist()))
    seen = {start}
    frontier = [start]
    while frontier:
        following = []
        for config in frontier:
            if config == goal:
                return True
            for step in itertools.product(*(options(cell) for cell in config)):
                if len(set(step)) < len(step) or step in seen:
                    continue
                swap = any(
                    step[i] == config[j] and step[j] == config[i]
                    for i in range(len(config))
                    for j in range(i + 1, len(config))
                )
                if not swap:
                    seen.add(step)
                    following.append(step)
        frontier = following
    return False


@pytest.mark.parametrize(
    ("name", "count", "min_solved"),
    [
        ("8_agents_20_size_0.3_density", 20, 20),
        ("32_agents_20_size_0.3_density", 10, 10),
        # The densest set: all but one of its 100 instances (87, unsolved by lacam3 as well) are
        # solved within 0.1 s of CPU time (docs/lacam.md); one miss is allowed for a loaded
        # machine.
        ("64_agents_20_size_0.3_density", 8, 7),
        ("64_agents_80_size_0.3_density", 2, 2),
    ],
)
def test_pico_plans_are_valid(name: str, count: int, min_solved: int) -> None:
    solved = 0
    for instance in load_pico_set(name)[:count]:
        paths, stats = plan(instance, time_limit=0.5)
        if paths is None:
            assert stats["reason"] == "timeout"
            assert stats["runtime_s"] < 0.5 + 0.25
            continue
        solved += 1
        _assert_valid(instance, paths)
        assert paths.shape[1:] == (instance.num_agents, 2)
    assert solved >= min_solved


def test_swap_in_corridor_uses_the_side_pocket() -> None:
    instance = _instance(["#####", ".....", "##.##"], [(1, 0), (1, 4)], [(1, 4), (1, 0)])
    paths, _ = plan(instance, time_limit=2.0)
    assert paths is not None
    _assert_valid(instance, paths)
    visited = {tuple(cell) for cell in paths.reshape(-1, 2).tolist()}
    assert (2, 2) in visited


def test_swap_in_dead_end_corridor_is_unsolvable() -> None:
    instance = _instance(["....."], [(0, 0), (0, 4)], [(0, 4), (0, 0)])
    paths, stats = plan(instance, time_limit=5.0)
    assert paths is None
    assert stats["reason"] == "no_solution"
    assert stats["runtime_s"] < 0.5


def test_goal_in_another_component_is_unsolvable() -> None:
    instance = _instance(["..#.."], [(0, 0)], [(0, 4)])
    paths, stats = plan(instance, time_limit=1.0)
    assert paths is None
    assert stats["reason"] == "no_solution"


def test_rotation_is_allowed() -> None:
    # Four agents on a 2x2 map, each to the next cell clockwise: only a rotation solves it.
    cells = [(0, 0), (0, 1), (1, 1), (1, 0)]
    instance = _instance(["..", ".."], cells, cells[1:] + cells[:1])
    paths, _ = plan(instance, time_limit=2.0)
    assert paths is not None
    _assert_valid(instance, paths)
    assert paths.shape[0] == 2


def test_following_is_allowed() -> None:
    instance = _instance(["..."], [(0, 1), (0, 0)], [(0, 2), (0, 1)])
    paths, _ = plan(instance, time_limit=2.0)
    assert paths is not None
    _assert_valid(instance, paths)
    assert paths.shape[0] == 2


def test_agents_already_on_goals() -> None:
    instance = _instance(["...", "..."], [(0, 0), (1, 2)], [(0, 0), (1, 2)])
    paths, stats = plan(instance, time_limit=1.0)
    assert paths is not None
    assert paths.shape == (1, 2, 2)
    assert stats["iterations"] == 0


def test_time_limit_is_honoured() -> None:
    # A crowded open 40x40 map plus a dead-end corridor in which two agents must swap: no plan
    # exists, but proving it means enumerating every configuration of 400 agents.
    rng = np.random.default_rng(3)
    height, width = 42, 40
    grid = np.zeros((height, width), dtype=bool)
    grid[40, :] = True
    grid[41, 10:] = True
    open_cells = np.argwhere(~grid[:40])
    picks = rng.choice(len(open_cells), size=(2, 400), replace=False)
    starts = np.concatenate([open_cells[picks[0]], [[41, 0], [41, 9]]])
    goals = np.concatenate([open_cells[picks[1]], [[41, 9], [41, 0]]])
    instance = SimpleNamespace(grid=grid, starts=starts, goals=goals)
    # 0.3 s, not less: with both cores shared by four processes the per-agent precomputation
    # alone took a 0.05 s limit, so no iteration ran and the test said nothing about the search.
    paths, stats = plan(instance, time_limit=0.3)
    assert paths is None
    assert stats["reason"] == "timeout"
    assert stats["runtime_s"] < 0.3 + 0.25
    assert stats["iterations"] > 0


def test_deterministic_given_seed() -> None:
    instance = load_pico_set("64_agents_20_size_0.3_density")[1]
    first, first_stats = plan(instance, time_limit=2.0, seed=7)
    second, second_stats = plan(instance, time_limit=2.0, seed=7)
    assert first is not None and second is not None
    np.testing.assert_array_equal(first, second)
    for key in ("iterations", "high_level_nodes", "configurations", "low_level_nodes"):
        assert first_stats[key] == second_stats[key]


def test_without_swap_technique_plans_are_valid() -> None:
    for instance in load_pico_set("32_agents_20_size_0.3_density")[:5]:
        paths, stats = plan(instance, time_limit=0.2, swap=False)
        if paths is not None:
            _assert_valid(instance, paths)
        else:
            assert stats["reason"] == "timeout"


def test_single_search_without_restarts() -> None:
    instance = load_pico_set("32_agents_20_size_0.3_density")[0]
    paths, stats = plan(instance, time_limit=1.0, restart_iterations=None)
    assert paths is not None
    _assert_valid(instance, paths)
    assert stats["restarts"] == 0


def test_restarts_keep_plans_valid() -> None:
    # A budget of one iteration forces restarts on any instance that needs a search.
    instance = load_pico_set("16_agents_20_size_0.3_density")[0]
    paths, stats = plan(instance, time_limit=2.0, restart_iterations=1)
    assert paths is not None
    _assert_valid(instance, paths)
    assert stats["restarts"] >= 1


@pytest.mark.parametrize("bad", [0, -3, 1.5, True])
def test_bad_restart_budget_raises(bad) -> None:
    instance = _instance(["..."], [(0, 0)], [(0, 2)])
    with pytest.raises(ValueError, match="restart_iterations"):
        plan(instance, time_limit=1.0, restart_iterations=bad)


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), "1", True])
def test_bad_time_limit_raises(bad) -> None:
    instance = _instance(["..."], [(0, 0)], [(0, 2)])
    with pytest.raises(ValueError, match="time_limit"):
        plan(instance, time_limit=bad)


def test_bad_instance_raises() -> None:
    with pytest.raises(ValueError, match=r"starts\[1\]"):
        plan(_instance(["..#"], [(0, 0), (0, 2)], [(0, 1), (0, 0)]), time_limit=1.0)
    with pytest.raises(ValueError, match="share cell"):
        plan(_instance(["..."], [(0, 0), (0, 1)], [(0, 2), (0, 2)]), time_limit=1.0)


@given(
    size=st.integers(3, 8),
    density=st.sampled_from([0.0, 0.1, 0.2, 0.3, 0.4]),
    agents=st.integers(1, 8),
    seed=st.integers(0, 2**31 - 1),
)
def test_random_instances_give_valid_plans(size, density, agents, seed) -> None:
    try:
        instance = random_instance(size, density, agents, seed)
    except ValueError:
        return  # the map cannot hold that many agents
    paths, stats = plan(instance, time_limit=0.5, seed=seed % 5)
    if paths is not None:
        _assert_valid(instance, paths)
    else:
        assert stats["reason"] in ("timeout", "no_solution")


@settings(max_examples=40)
@given(
    size=st.integers(2, 4),
    density=st.sampled_from([0.0, 0.2, 0.4]),
    agents=st.integers(1, 3),
    seed=st.integers(0, 2**31 - 1),
)
def test_tiny_instances_match_exhaustive_search(size, density, agents, seed) -> None:
    try:
        instance = random_instance(size, density, agents, seed)
    except ValueError:
        return
    paths, stats = plan(instance, time_limit=10.0, restart_iterations=None)
    restarted, _ = plan(instance, time_limit=10.0, restart_iterations=4)
    assert (restarted is None) == (paths is None)
    # Completeness: with a generous limit the search ends, and it finds a plan exactly when
    # one exists.
    assert stats.get("reason") != "timeout"
    assert (paths is not None) == _solvable(instance)
    if paths is not None:
        _assert_valid(instance, paths)
