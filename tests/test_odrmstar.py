"""ODrM* (paper III-C): validity, optimality at inflation 1 against brute force, time-outs."""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from cramp.experts import odrmstar
from cramp.experts.bruteforce import plan_optimal
from cramp.experts.odrm_search import is_subcollection, merge_collisions
from cramp.experts.solution import path_metrics
from cramp.experts.validation import validate
from cramp.instances import Instance, random_instance


def _instance(rows, starts, goals):
    grid = np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)
    return Instance(grid, starts, goals)


# Hand-made instances that force conflicts: every one needs agents to give way.
HAND_MADE = {
    # Two agents swap ends of a corridor with a one-cell pocket in the middle.
    "corridor_pocket_swap": _instance(
        ["#####", ".....", "##.##"], [[1, 0], [1, 4]], [[1, 4], [1, 0]]
    ),
    # An agent parked on its goal in a corridor must step into the pocket and come back.
    "parked_on_goal": _instance(["....", "#.##"], [[0, 0], [0, 1]], [[0, 3], [0, 1]]),
    # Three agents cross through one junction cell of a plus-shaped map.
    "plus_junction": _instance(
        ["##.##", "##.##", ".....", "##.##", "##.##"],
        [[2, 0], [0, 2], [2, 4]],
        [[2, 4], [4, 2], [0, 2]],
    ),
    # Four agents rotate around a 2x2 block inside a 3x3 ring, plus a goal pocket.
    "ring_of_four": _instance(
        ["...", ".#.", "..."], [[0, 0], [0, 2], [2, 2], [2, 0]], [[2, 2], [2, 0], [0, 0], [0, 2]]
    ),
    # A dead-end pocket: the inner agent must get out past the outer one.
    "dead_end_pocket": _instance(
        ["#####", "#...#", "###.#", "#...."], [[1, 1], [1, 2], [3, 4]], [[3, 4], [1, 1], [1, 3]]
    ),
}


# The inflation-1 search slows down sharply on the rare tiny maps whose optimum forces long
# detours around cycles (e.g. SoC 48 on a 5x5 map: seconds to minutes, see docs/experts.md);
# the exhaustive comparisons keep to optima up to this bound.
MAX_OPTIMUM = 24


def _check_plan(instance, paths):
    report = validate(instance, paths)
    assert report.ok, str(report)


@pytest.mark.parametrize("name", sorted(HAND_MADE))
def test_hand_made_conflicts_are_optimal_at_inflation_one(name):
    instance = HAND_MADE[name]
    reference, optimum = plan_optimal(instance)
    assert reference is not None
    assert path_metrics(reference, instance.goals)["sum_of_costs"] == optimum
    paths, info = odrmstar.plan(instance, inflation=1.0, time_limit=10.0)
    assert info["status"] == "solved"
    _check_plan(instance, paths)
    assert path_metrics(paths, instance.goals)["sum_of_costs"] == optimum == info["cost"]


def test_parked_agent_pays_for_its_waits():
    # Optimal: agent 1 steps into the pocket at t=1 while agent 0 follows into its cell, and
    # follows agent 0 back at t=2: arrivals 3 (agent 0) + 2 (agent 1).
    paths, info = odrmstar.plan(HAND_MADE["parked_on_goal"], inflation=1.0)
    metrics = path_metrics(paths, HAND_MADE["parked_on_goal"].goals)
    assert metrics["sum_of_costs"] == 3 + 2 == info["cost"]
    assert paths[1, 1].tolist() == [1, 1]


@st.composite
def tiny_instances(draw):
    height = draw(st.integers(2, 5))
    width = draw(st.integers(2, 5))
    cells = [(r, c) for r in range(height) for c in range(width)]
    walls = draw(st.sets(st.sampled_from(cells), max_size=len(cells) // 3))
    free = [cell for cell in cells if cell not in walls]
    num_agents = draw(st.integers(2, min(4, len(free))))
    starts = draw(st.permutations(free))[:num_agents]
    goals = draw(st.permutations(free))[:num_agents]
    grid = np.zeros((height, width), dtype=bool)
    for cell in walls:
        grid[cell] = True
    try:
        return Instance(grid, starts, goals)
    except ValueError:
        assume(False)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(tiny_instances())
def test_inflation_one_matches_brute_force(instance):
    reference, optimum = plan_optimal(instance)
    assume(reference is not None and optimum <= MAX_OPTIMUM)
    paths, info = odrmstar.plan(instance, inflation=1.0, time_limit=10.0)
    assert info["status"] == "solved", info
    _check_plan(instance, paths)
    assert path_metrics(paths, instance.goals)["sum_of_costs"] == optimum


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(tiny_instances(), st.sampled_from([1.5, 2.0, 5.0]))
def test_inflated_cost_is_within_the_bound(instance, inflation):
    reference, optimum = plan_optimal(instance)
    assume(reference is not None and optimum <= MAX_OPTIMUM)
    paths, info = odrmstar.plan(instance, inflation=inflation, time_limit=10.0)
    assert info["status"] == "solved", info
    _check_plan(instance, paths)
    assert optimum <= path_metrics(paths, instance.goals)["sum_of_costs"] <= inflation * optimum


@pytest.mark.parametrize("density", [0.1, 0.2, 0.3])
def test_random_20x20_with_8_agents_is_solved_and_valid(density):
    for seed in range(3):
        instance = random_instance(20, density, 8, seed)
        paths, info = odrmstar.plan(instance, time_limit=5.0)
        assert info["status"] == "solved", (seed, info)
        _check_plan(instance, paths)


def test_time_out_is_a_normal_result():
    instance = random_instance(20, 0.3, 64, 1)
    paths, info = odrmstar.plan(instance, inflation=1.0, time_limit=0.05)
    assert paths is None and info["status"] == "timeout"


def test_shared_goal_is_reported_infeasible_without_search():
    class Raw:  # Instance itself rejects shared goals, the planner still must not hang
        grid = np.zeros((2, 2), dtype=bool)
        starts = np.array([[0, 0], [1, 1]])
        goals = np.array([[0, 1], [0, 1]])

    paths, info = odrmstar.plan(Raw(), time_limit=1.0)
    assert paths is None and info["status"] == "infeasible" and "share" in info["reason"]


def test_agents_already_on_goals_give_a_single_step_plan():
    instance = _instance(["..."], [[0, 0], [0, 2]], [[0, 0], [0, 2]])
    paths, info = odrmstar.plan(instance)
    assert paths.shape == (1, 2, 2) and info["cost"] == 0


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"inflation": 0.5}, "inflation"),
        ({"inflation": "2"}, "inflation"),
        ({"time_limit": 0}, "time_limit"),
        ({"time_limit": float("nan")}, "time_limit"),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        odrmstar.plan(HAND_MADE["parked_on_goal"], **kwargs)


def test_collision_set_merging():
    a, b, c = frozenset({0, 1}), frozenset({2, 3}), frozenset({1, 2})
    assert merge_collisions((a,), (b,)) == (a, b)
    assert merge_collisions((a, b), (c,)) == (frozenset({0, 1, 2, 3}),)
    assert is_subcollection((a,), (frozenset({0, 1, 5}),))
    assert not is_subcollection((c,), (a, b))


@pytest.mark.slow
def test_many_random_5x5_instances_with_3_or_4_agents_match_brute_force():
    rng = np.random.default_rng(7)
    checked = 0
    while checked < 150:
        grid = rng.random((5, 5)) < 0.35
        free = np.argwhere(~grid)
        num_agents = int(rng.integers(3, 5))
        if len(free) < num_agents:
            continue
        starts = free[rng.choice(len(free), num_agents, replace=False)]
        goals = free[rng.choice(len(free), num_agents, replace=False)]
        try:
            instance = Instance(grid, starts, goals)
        except ValueError:
            continue
        reference, optimum = plan_optimal(instance)
        if reference is None or optimum > MAX_OPTIMUM:
            continue
        paths, info = odrmstar.plan(instance, inflation=1.0, time_limit=10.0)
        _check_plan(instance, paths)
        assert path_metrics(paths, goals)["sum_of_costs"] == optimum, info
        checked += 1
