"""LaCAM's time limit, guide paths and anytime refinement (cramp.experts.lacam and lacam_*)."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

import cramp.experts
from cramp.experts.lacam import plan, warmup
from cramp.experts.lacam_graph import distance_table, neighbor_table
from cramp.experts.lacam_guide import guide_paths
from cramp.experts.lacam_pibt import guide_lookup
from cramp.experts.lacam_refine import refine
from cramp.experts.pibt import seed_rng
from cramp.experts.solution import path_metrics
from cramp.experts.validation import validate
from cramp.instances import load_pico_set, random_instance


def _instance(rows: list[str], starts, goals):
    grid = np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)
    return SimpleNamespace(
        grid=grid,
        starts=np.array(starts, dtype=np.int64).reshape(-1, 2),
        goals=np.array(goals, dtype=np.int64).reshape(-1, 2),
    )


def _timed(instance, **options):
    began, cpu = time.perf_counter(), time.process_time()
    paths, stats = plan(instance, **options)
    stats["cpu_s"] = time.process_time() - cpu
    return paths, stats, time.perf_counter() - began


# What a loaded machine's scheduler may add to the wall clock (a process that is not running
# when its deadline passes notices it late); the CPU time gets only the 10 %.
_SCHEDULER_SLACK = 0.1


def test_warmup_is_exported_and_runs_once() -> None:
    assert cramp.experts.warmup is warmup
    warmup()
    assert warmup() == 0.0


# Team sizes where building the distance table alone takes longer than the limit (the
# 3000-agent case took 1.1 s at a 0.1 s limit before the table build read the clock), and one
# where the search itself runs into the deadline.
@pytest.mark.parametrize(
    ("size", "density", "agents", "limit"),
    [(100, 0.1, 3000, 0.1), (100, 0.1, 3000, 0.4), (64, 0.2, 1800, 0.3), (40, 0.0, 1200, 0.2)],
)
def test_time_limit_is_honoured_with_many_agents(size, density, agents, limit) -> None:
    warmup()
    instance = random_instance(size, density, agents, 5)
    paths, stats, wall = _timed(instance, time_limit=limit)
    assert stats["cpu_s"] <= 1.1 * limit, stats
    assert stats["runtime_s"] <= wall <= 1.1 * limit + _SCHEDULER_SLACK, (wall, stats)
    if paths is None:
        assert stats["reason"] == "timeout"
    else:
        assert validate(instance, paths).ok


def test_refinement_stops_at_the_deadline() -> None:
    warmup()
    instance = load_pico_set("64_agents_80_size_0.3_density")[0]
    paths, stats, wall = _timed(instance, time_limit=0.5, refine_patience=None)
    assert paths is not None
    assert validate(instance, paths).ok
    assert stats["refine_iterations"] > 0
    assert stats["cpu_s"] <= 0.55
    assert stats["runtime_s"] <= wall <= 0.55 + _SCHEDULER_SLACK


def test_runtime_accounts_for_every_phase() -> None:
    warmup()
    instance = load_pico_set("32_agents_20_size_0.3_density")[0]
    paths, stats, wall = _timed(instance, time_limit=2.0)
    assert paths is not None
    phases = stats["tables_s"] + stats["guide_s"] + stats["search_s"] + stats["refine_s"]
    assert phases <= stats["runtime_s"] <= wall
    assert "warmup_s" not in stats


def test_refinement_lowers_the_sum_of_costs_and_reports_it() -> None:
    instances = load_pico_set("32_agents_20_size_0.3_density")[:4]
    for instance in instances:
        raw, raw_stats = plan(instance, time_limit=2.0, refine=False)
        refined, stats = plan(instance, time_limit=2.0)
        assert raw is not None and refined is not None
        assert validate(instance, refined).ok
        cost = path_metrics(refined, instance.goals)["sum_of_costs"]
        raw_cost = path_metrics(raw, instance.goals)["sum_of_costs"]
        assert stats["sum_of_costs"] == cost
        assert raw_stats["sum_of_costs"] == raw_stats["initial_sum_of_costs"] == raw_cost
        assert stats["initial_sum_of_costs"] == raw_cost
        assert stats["lower_bound"] <= cost <= raw_cost
    assert stats["refine_improvements"] >= 0


def test_quality_on_a_small_pico_sample() -> None:
    # Measured on this sample: solved 10/10, SoC / LB 1.17 (32 agents) and 1.51 (64 agents);
    # the planner before the refinement and guide paths gave 1.70 and 2.40 (9/10 solved).
    for name, bound in (
        ("32_agents_20_size_0.3_density", 1.25),
        ("64_agents_20_size_0.3_density", 1.65),
    ):
        cost = lower = solved = 0
        for instance in load_pico_set(name)[:10]:
            paths, stats = plan(instance, time_limit=2.0)
            if paths is None:
                continue
            solved += 1
            cost += stats["sum_of_costs"]
            lower += stats["lower_bound"]
        assert solved == 10, name
        assert cost / lower <= bound, (name, cost / lower)


def test_hard_dense_instance_is_solved() -> None:
    # 64 agents on a 20x20 map at density 0.3: three agents must untangle in a dead-end pocket.
    # Plain LaCAM needed 8k-23k iterations (timing out at 2 s on some seeds); redrawing the
    # guide paths on every restart solves it in a few restarts.
    instance = load_pico_set("64_agents_20_size_0.3_density")[72]
    for seed in range(3):
        paths, stats = plan(instance, time_limit=2.0, seed=seed, refine=False)
        assert paths is not None, stats
        assert validate(instance, paths).ok


def test_guide_paths_lead_every_agent_to_its_goal() -> None:
    instance = load_pico_set("64_agents_20_size_0.3_density")[3]
    width = instance.grid.shape[1]
    neighbors, degree = neighbor_table(instance.grid)
    starts = (instance.starts[:, 0] * width + instance.starts[:, 1]).astype(np.int32)
    goals = (instance.goals[:, 0] * width + instance.goals[:, 1]).astype(np.int32)
    distance, complete = distance_table(neighbors, degree, goals, math.inf)
    assert complete == len(starts)
    keys, values, passes, collisions = guide_paths(
        neighbors, degree, distance, starts, goals, 10, seed_rng(0), math.inf
    )
    assert passes >= 2 and collisions >= 0
    num_cells = neighbors.shape[0]
    for agent in range(len(starts)):
        cell, steps = starts[agent], 0
        while cell != goals[agent]:
            following = guide_lookup(keys, values, np.int64(agent * num_cells + cell))
            assert following in neighbors[cell, : degree[cell]]
            cell, steps = following, steps + 1
        assert steps <= distance[agent, starts[agent]] + 10


def test_guide_and_swap_can_be_switched_off() -> None:
    instance = load_pico_set("16_agents_20_size_0.3_density")[0]
    for options in ({"guide": False}, {"swap": False}, {"guide": False, "refine": False}):
        paths, stats = plan(instance, time_limit=2.0, **options)
        assert paths is not None
        assert validate(instance, paths).ok
        assert ("guide_passes" in stats) == options.get("guide", True)


def test_refine_repairs_a_detour() -> None:
    # One agent walks a corridor the long way round a block; alone on the map, the
    # refinement must find its shortest path.
    rows = ["....", ".##.", "...."]
    grid = np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)
    neighbors, degree = neighbor_table(grid)
    width = 4
    detour = [(1, 0), (0, 0), (0, 1), (0, 2), (0, 3), (1, 3), (2, 3), (2, 2), (2, 1), (2, 0)]
    configs = np.array([[r * width + c] for r, c in detour], dtype=np.int32)
    starts = configs[0].copy()
    goals = configs[-1].copy()
    distance, _ = distance_table(neighbors, degree, goals, math.inf)
    out, counters = refine(
        configs, starts, goals, neighbors, degree, distance, seed_rng(0), math.inf, 4, 16, 100
    )
    assert counters[2] == 9 and counters[3] == 1
    assert out.shape == (2, 1)
    assert out[-1, 0] == goals[0]


def test_refine_keeps_conflict_rules_in_a_corridor_with_a_pocket() -> None:
    instance = _instance(["#####", ".....", "##.##"], [(1, 0), (1, 4)], [(1, 4), (1, 0)])
    paths, stats = plan(instance, time_limit=2.0, refine_patience=None)
    assert paths is not None
    report = validate(instance, paths)
    assert report.ok, str(report)
    # Optimal (11): one agent steps into the pocket, the other waits one step for it.
    assert stats["sum_of_costs"] == path_metrics(paths, instance.goals)["sum_of_costs"]
    assert stats["sum_of_costs"] <= 11


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_bad_refine_options_raise(bad) -> None:
    instance = _instance(["..."], [(0, 0)], [(0, 2)])
    with pytest.raises(ValueError, match="refine_patience"):
        plan(instance, time_limit=1.0, refine_patience=bad)
    with pytest.raises(ValueError, match="neighborhood"):
        plan(instance, time_limit=1.0, neighborhood=bad)
