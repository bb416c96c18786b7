"""``cramp.solve``: dispatch, argument errors, time-outs and the Solution it returns."""

import numpy as np
import pytest

import cramp
from cramp import planning
from cramp.instances import Instance, random_instance


def _instance():
    grid = np.array([[c == "#" for c in row] for row in ["#####", ".....", "##.##"]])
    return Instance(grid, [[1, 0], [1, 4]], [[1, 4], [1, 0]])


@pytest.mark.parametrize("planner", ["odrmstar", "lacam"])
def test_solve_returns_a_valid_solution(planner):
    instance = _instance()
    solution = cramp.solve(instance, planner=planner, time_limit=5.0)
    assert isinstance(solution, cramp.Solution)
    assert solution.success and solution.planner == planner
    assert solution.paths.shape[1:] == (2, 2) and solution.paths.dtype == np.int64
    assert cramp.validate(instance, solution.paths).ok
    assert solution.makespan == solution.paths.shape[0] - 1
    assert solution.sum_of_costs >= 8 and solution.total_moves >= 8
    assert solution.runtime_s > 0
    assert cramp.Solution.from_json(solution.to_json()) == solution


def test_odrmstar_inflation_one_is_optimal_here():
    solution = cramp.solve(_instance(), planner="odrmstar", inflation=1.0)
    # One agent ducks into the pocket, the other waits one step for it: 5 + 6 (brute force).
    assert solution.sum_of_costs == 11


def test_time_out_is_unsuccessful_not_an_exception():
    instance = random_instance(20, 0.3, 64, 1)
    solution = cramp.solve(instance, planner="odrmstar", inflation=1.0, time_limit=0.05)
    assert not solution.success and solution.paths is None
    assert solution.info["status"] == "timeout"
    assert solution.makespan is None
    assert cramp.Solution.from_json(solution.to_json()) == solution


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"planner": "dijkstra"}, "planner"),
        ({"planner": 3}, "planner"),
        ({"time_limit": 0}, "time_limit"),
        ({"time_limit": -1.0}, "time_limit"),
        ({"time_limit": "5"}, "time_limit"),
        ({"inflation": 0.99}, "inflation"),
        ({"inflation": None}, "inflation"),
        ({"planner": "lacam", "inflation": 2.0}, "inflation"),
    ],
)
def test_bad_arguments_raise_value_error_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        cramp.solve(_instance(), **kwargs)


def test_unknown_planner_lists_the_known_ones():
    with pytest.raises(ValueError, match="odrmstar") as caught:
        cramp.solve(_instance(), planner="nope")
    assert "lacam" in str(caught.value)


def test_instance_type_is_checked():
    with pytest.raises(ValueError, match="instance"):
        cramp.solve("map.txt")


def test_registry_accepts_new_planners_without_touching_solve():
    instance = _instance()
    calls = []

    def waiting_planner(inst, *, time_limit, patience=1):
        calls.append((time_limit, patience))
        return np.asarray(inst.starts)[None].repeat(patience + 1, axis=0), {"note": "waits"}

    planning.register_planner(
        "test-waiter",
        waiting_planner,
        options=("patience",),
        defaults={"patience": 2},
        collision_free=False,
    )
    try:
        assert "test-waiter" in planning.available_planners()
        solution = cramp.solve(instance, planner="test-waiter", time_limit=1.0)
        assert calls == [(1.0, 2)]
        assert not solution.success and solution.paths.shape == (3, 2, 2)
        assert solution.info["note"] == "waits"
        with pytest.raises(ValueError, match="already registered"):
            planning.register_planner("test-waiter", waiting_planner)
    finally:
        planning._REGISTRY.pop("test-waiter", None)


def test_conflicting_plan_from_a_collision_free_planner_is_a_bug():
    def broken(inst, *, time_limit):
        starts = np.asarray(inst.starts)
        return np.stack([starts, starts[::-1]]), {}

    planning.register_planner("test-broken", broken)
    try:
        with pytest.raises(RuntimeError, match="invalid plan"):
            cramp.solve(_instance(), planner="test-broken")
    finally:
        planning._REGISTRY.pop("test-broken", None)
