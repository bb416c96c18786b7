"""Planners run instance by instance through ``cramp.solve``, in worker processes (Paper IV).

``pibt`` (no learning) acts step by step under the set's protocol: it gets the set's
collision system and step cap, and its executed paths are scored like a policy's episode.
ODrM* and LaCAM plans are evaluated *as plans*: `cramp.solve` returns joint paths, the
independent checker `cramp.validate` confirms them (no vertex or swap conflict, unit moves, on
free cells, ending on the goals), and the metrics come from the paths with no collisions. LaCAM
plans contain *following* moves (A enters the cell B leaves in the same step) that the
``priority`` rule would not execute in index order, so they are not replayed in the env; the
plan is the answer. A plan longer than the set's step cap fails at the cap, like an episode.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from cramp.evaluation.config import CENTRALISED_PLANNERS, SEARCH_PLANNERS, STEPWISE_PLANNERS
from cramp.evaluation.metrics import EpisodeRecord, episode_metrics, make_record
from cramp.evaluation.protocol import InstanceSet
from cramp.experts.registry import solve
from cramp.experts.validation import validate

__all__ = [
    "CENTRALISED_PLANNERS",
    "SEARCH_PLANNERS",
    "plan_instance",
    "planner_pool",
    "run_planner_on_set",
]



def plan_instance(task: tuple[str, Any, float, int, dict[str, Any]]) -> dict[str, Any]:
    """Plan one instance: ``task = (planner, instance, time_limit, max_steps, options)``;
    returns the `episode_metrics` of the plan plus ``paths``, ``runtime_s`` and ``note``.
    Module-level so a worker pool can pickle it."""
    planner, instance, time_limit, max_steps, options = task
    solution = solve(instance, planner=planner, time_limit=float(time_limit), **options)
    note = ""
    paths = solution.paths
    if planner in STEPWISE_PLANNERS and paths is not None:
        # Executed step by step: a failure is an episode that ran to the cap, scored as one.
        metrics = episode_metrics(
            paths, instance.goals, max_steps,
            collisions=[solution.info.get(f"collisions_{kind}", 0)
                        for kind in ("agent", "obstacle", "bounds")],
            non_stay_actions=int(solution.info.get("moves", 0)),
        )
        metrics.update(paths=paths, runtime_s=float(solution.runtime_s), note="")
        return metrics
    if paths is None or not solution.success:
        reason = solution.info.get("reason") or solution.info.get("status") or "no plan"
        note = f"{planner}: {reason}"
        paths = None
    else:
        report = validate(instance, paths)
        if not report.ok:
            note = f"{planner}: invalid plan: {report.messages[0]}"
            paths = None
    if paths is None:
        # No usable plan: the agents never move, and the episode fails at the cap.
        paths = np.asarray(instance.starts, dtype=np.int64)[None]
        metrics = episode_metrics(paths, instance.goals, max_steps)
        metrics["success"] = False
        metrics["makespan"] = int(max_steps)
    else:
        metrics = episode_metrics(paths, instance.goals, max_steps)
        if not metrics["success"]:
            note = f"{planner}: plan makespan {solution.makespan} exceeds the {max_steps}-step cap"
        paths = paths[: int(max_steps) + 1]
    metrics.update(paths=paths, runtime_s=float(solution.runtime_s), note=note)
    return metrics


def planner_pool(workers: int) -> Any:
    """A process pool of ``workers`` (None for 1) to share across sets: starting spawned
    workers costs seconds (imports, numba cache loads), so one pool serves a whole suite."""
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if workers == 1:
        return None
    # spawn: the parent may hold torch/numba threads, which fork would copy in a broken state.
    return multiprocessing.get_context("spawn").Pool(processes=int(workers))


Task = tuple[str, Any, float, int, dict[str, Any]]


def _results(tasks: list[Task], pool: Any) -> Iterator[dict[str, Any]]:
    if pool is None or len(tasks) <= 1:
        yield from map(plan_instance, tasks)
    else:
        yield from pool.imap(plan_instance, tasks, chunksize=1)


def run_planner_on_set(
    planner: str,
    instance_set: InstanceSet,
    *,
    time_limit: float,
    workers: int = 1,
    pool: Any = None,
    progress: Callable[[int], None] | None = None,
    seed: int = 0,
) -> list[EpisodeRecord]:
    """Plan every instance of ``instance_set`` with ``planner`` (one of `SEARCH_PLANNERS`)
    in ``pool`` (from `planner_pool`), or else in ``workers`` processes started for this set;
    one `EpisodeRecord` per instance, in the set's order. ``progress`` is called with 1 after
    each instance."""
    if planner not in SEARCH_PLANNERS:
        raise ValueError(f"unknown search planner {planner!r}; choose one of {SEARCH_PLANNERS}")
    options: dict[str, Any] = {}
    if planner in STEPWISE_PLANNERS:
        options = {"collision_system": instance_set.collision_system,
                   "max_steps": int(instance_set.max_steps), "seed": int(seed)}
    own_pool = planner_pool(workers) if pool is None and len(instance_set.instances) > 1 else None
    tasks = [
        (planner, instance, float(time_limit), instance_set.max_steps, options)
        for instance in instance_set.instances
    ]
    records = []
    try:
        for index, result in enumerate(_results(tasks, pool if pool is not None else own_pool)):
            records.append(make_record(instance_set, index, planner, result))
            if progress is not None:
                progress(1)
    finally:
        if own_pool is not None:
            own_pool.terminate()
    return records
