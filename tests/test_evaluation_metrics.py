"""Metric definitions on hand-made episodes (docs/evaluation.md, "Metrics")."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cramp.evaluation.metrics import EpisodeRecord, aggregate, episode_metrics
from cramp.evaluation.policies import goal_greedy_policy, run_policy, stay_policy
from cramp.instances import Instance

GOALS = np.array([[0, 2], [2, 2]])


def test_plan_metrics_count_arrivals_and_position_changes():
    # Agent 0 walks (0,0) -> (0,2) in two steps; agent 1 starts on its goal and stays.
    paths = np.array([[[0, 0], [2, 2]], [[0, 1], [2, 2]], [[0, 2], [2, 2]]])
    m = episode_metrics(paths, GOALS, 256)
    assert m["success"] is True
    assert (m["makespan"], m["total_moves"], m["sum_of_costs"]) == (2, 2, 2)
    assert m["agents_on_goal"] == 2
    assert m["collisions_agent"] + m["collisions_obstacle"] + m["collisions_bounds"] == 0


def test_leaving_the_goal_delays_the_arrival():
    # Agent 1 steps off its goal at t=1 and returns at t=2: it arrives at 2, not 0.
    paths = np.array([[[0, 0], [2, 2]], [[0, 1], [2, 1]], [[0, 2], [2, 2]], [[0, 2], [2, 2]]])
    m = episode_metrics(paths, GOALS, 256)
    assert (m["makespan"], m["sum_of_costs"], m["total_moves"]) == (2, 4, 4)


def test_failed_episode_counts_the_cap():
    # Agent 0 never reaches (0,2) within the 3-step cap; agent 1 is on its goal throughout.
    paths = np.array([[[0, 0], [2, 2]]] * 4)
    m = episode_metrics(paths, GOALS, 3, collisions=(1, 2, 3), non_stay_actions=5)
    assert m["success"] is False
    assert m["makespan"] == 3
    assert m["sum_of_costs"] == 3 + 0
    assert m["total_moves"] == 5
    assert (m["collisions_agent"], m["collisions_obstacle"], m["collisions_bounds"]) == (1, 2, 3)
    assert m["agents_on_goal"] == 1


def test_plan_longer_than_the_cap_fails_at_the_cap():
    paths = np.array([[[0, 0], [2, 2]], [[0, 1], [2, 2]], [[0, 2], [2, 2]]])
    m = episode_metrics(paths, GOALS, 1)
    assert m["success"] is False and m["makespan"] == 1 and m["sum_of_costs"] == 1
    assert m["total_moves"] == 1


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="positions must be"):
        episode_metrics(np.zeros((3, 3, 2)), GOALS, 10)
    with pytest.raises(ValueError, match="collisions"):
        episode_metrics(np.zeros((1, 2, 2)), GOALS, 10, collisions=(1, 2))


def _record(success: bool, makespan: int, collisions: int) -> EpisodeRecord:
    return EpisodeRecord(
        suite="s", set_name="x", instance=0, instance_id="0", planner="p", num_agents=2,
        height=3, width=3, density=0.0, max_steps=10, collision_system="priority",
        success=success, makespan=makespan, total_moves=makespan, sum_of_costs=makespan,
        collisions_agent=collisions, collisions_obstacle=0, collisions_bounds=1,
        agents_on_goal=2 if success else 1, runtime_s=0.5,
    )


def test_aggregate_over_successes_and_over_all():
    summary = aggregate([_record(True, 4, 0), _record(True, 6, 2), _record(False, 10, 4)])
    assert summary["success_rate"] == pytest.approx(200 / 3)
    assert summary["makespan_success"] == 5.0
    assert summary["makespan_all"] == pytest.approx(20 / 3)
    assert summary["collisions_total_success"] == 2.0  # (0+1 + 2+1) / 2
    assert summary["collisions_total_all"] == pytest.approx(3.0)  # (1 + 3 + 5) / 3
    nothing = aggregate([_record(False, 10, 0)])
    assert nothing["success_rate"] == 0.0 and math.isnan(nothing["makespan_success"])


def _scripted(script: list[list[list[int]]]):
    """A policy that plays script[step][env] (one action per agent), then stays."""
    state = {"step": 0}

    def act(td):
        step = state["step"]
        state["step"] += 1
        b, a = td.get(("agents", "action_mask")).shape[:2]
        if step >= len(script):
            return torch.zeros((b, a), dtype=torch.int64)
        return torch.tensor(script[step], dtype=torch.int64)

    return act


def test_executed_episode_counts_moves_collisions_and_freezes_finished_envs():
    # Env 0 (2x3, obstacle at (1,0)): agent 0 (0,0)->(0,2), agent 1 (1,1)->(1,2).
    grid = np.zeros((2, 3), dtype=bool)
    grid[1, 0] = True
    hard = Instance(grid, [[0, 0], [1, 1]], [[0, 2], [1, 2]])
    # Env 1 (1x4): both agents reach their goals on step 1.
    easy = Instance(np.zeros((1, 4), dtype=bool), [[0, 0], [0, 3]], [[0, 1], [0, 2]])
    script = [
        [[2, 1], [4, 3]],  # a0 into the obstacle; a1 up to (0,1) | env 1 done
        [[4, 0], [3, 4]],  # a0 into a1 (agent collision) | env 1 must not move any more
        [[3, 2], [0, 0]],  # a0 off the map (bounds); a1 back down to (1,1)
        [[4, 4], [0, 0]],  # a0 -> (0,1); a1 -> (1,2) its goal
        [[4, 0], [0, 0]],  # a0 -> (0,2) its goal: done at step 5
    ]
    hard_result, easy_result = run_policy(_scripted(script), [hard, easy], "priority", 20)
    assert hard_result["success"] is True
    assert hard_result["makespan"] == 5
    assert hard_result["total_moves"] == 5 + 3  # non-stay actions, failed ones included
    collisions = [hard_result[f"collisions_{k}"] for k in ("agent", "obstacle", "bounds")]
    assert collisions == [1, 1, 1]
    assert hard_result["sum_of_costs"] == 5 + 4
    assert hard_result["paths"].shape == (6, 2, 2)
    assert easy_result["success"] is True
    assert (easy_result["makespan"], easy_result["total_moves"]) == (1, 2)
    assert easy_result["paths"].shape == (2, 2, 2)


def test_baselines_stay_fails_at_the_cap_and_greedy_solves_an_open_map():
    open_map = Instance(np.zeros((4, 4), dtype=bool), [[0, 0], [3, 3]], [[0, 3], [3, 0]])
    (stayed,) = run_policy(stay_policy, [open_map], "priority", 7)
    assert stayed["success"] is False and stayed["makespan"] == 7
    assert stayed["total_moves"] == 0 and stayed["sum_of_costs"] == 14
    (greedy,) = run_policy(goal_greedy_policy, [open_map], "priority", 7)
    assert greedy["success"] is True and greedy["makespan"] == 3
