"""ODrM*, the expert that CRAMP imitates (paper III-C, as in PRIMAL): pure Python, no compiler.

`plan` solves one instance with recursive M* plus operator decomposition (the search itself is
in `cramp.experts.odrm_search`, the per-instance tables in `cramp.experts.odrm_grid`). PRIMAL
called its C++ ODrM* with inflation 2 and a 5 s limit for demonstrations; those are the
defaults here. With ``inflation=1`` the plan is optimal in sum of costs (waiting on the goal is
free until the agent leaves it again, see `cramp.experts.solution`).
"""

from __future__ import annotations

import numbers
import time
from typing import Any

import numpy as np

from cramp.experts.odrm_grid import build_tables, unreachable_agents
from cramp.experts.odrm_search import SearchContext, SearchTimeout

DEFAULT_INFLATION = 2.0
DEFAULT_TIME_LIMIT = 5.0


def check_options(options: dict[str, Any]) -> None:
    """The registry's option check for ``planner="odrmstar"``: ``inflation`` a number >= 1
    (``ValueError`` naming it)."""
    inflation = options.get("inflation", DEFAULT_INFLATION)
    if (
        isinstance(inflation, bool)
        or not isinstance(inflation, numbers.Real)
        or not np.isfinite(inflation)  # type: ignore[call-overload]  # any Real, as before
        or inflation < 1
    ):
        raise ValueError(f"argument 'inflation' must be a number >= 1, got {inflation!r}")


def check_arguments(time_limit: float, inflation: float) -> None:
    """Raise ``ValueError`` naming the argument when a limit or the inflation is unusable."""
    if isinstance(time_limit, bool) or not isinstance(time_limit, (int, float)):
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
    if not np.isfinite(time_limit) or time_limit <= 0:
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
    if isinstance(inflation, bool) or not isinstance(inflation, (int, float)):
        raise ValueError(f"inflation must be a number >= 1, got {inflation!r}")
    if not np.isfinite(inflation) or inflation < 1.0:
        raise ValueError(f"inflation must be a number >= 1, got {inflation!r}")


def plan(
    instance: Any,
    *,
    time_limit: float = DEFAULT_TIME_LIMIT,
    inflation: float = DEFAULT_INFLATION,
) -> tuple[np.ndarray | None, dict[str, Any]]:
    """Plan conflict-free paths for all agents of ``instance`` with ODrM* (paper III-C).

    Returns ``(paths, info)``: ``paths`` is ``int64[T+1, A, 2]`` (``paths[0]`` = starts, every
    agent on its goal at ``T``) or ``None`` when no plan was found. ``info["status"]`` is
    ``"solved"``, ``"timeout"`` (the limit passed; no partial plan is returned because an
    unfinished M* search has no joint path that reaches the goals) or ``"infeasible"`` (a goal
    is unreachable, two agents share a goal, or the search space was exhausted).
    ``info`` also counts ``expansions``, sub-planner ``subproblems`` and ``queries``.
    """
    check_arguments(time_limit, inflation)
    began = time.perf_counter()
    grid = np.asarray(instance.grid, dtype=bool)
    starts = np.asarray(instance.starts, dtype=np.int64)
    goals = np.asarray(instance.goals, dtype=np.int64)
    num_agents = int(starts.shape[0])
    info: dict[str, Any] = {
        "inflation": float(inflation),
        "expansions": 0,
        "subproblems": 0,
        "queries": 0,
    }

    goal_cells = {tuple(goal) for goal in goals.tolist()}
    if len(goal_cells) != num_agents:
        return None, {**info, "status": "infeasible", "reason": "two agents share a goal"}
    tables = build_tables(grid, starts, goals)
    stuck = unreachable_agents(tables)
    if stuck:
        return None, {
            **info,
            "status": "infeasible",
            "reason": f"goal unreachable for agent(s) {stuck}",
        }
    if num_agents == 0:
        return np.zeros((1, 0, 2), dtype=np.int64), {**info, "status": "solved"}

    context = SearchContext(tables, inflation, deadline=began + float(time_limit))
    top = context.subplanner(frozenset(range(num_agents)))
    try:
        path = top.search(tables.starts, (0,) * num_agents)
    except SearchTimeout:
        path = None
        status = "timeout"
    else:
        status = "solved" if path is not None else "infeasible"
    info.update(
        expansions=context.expansions,
        subproblems=len(context.subplanners) - 1,
        queries=context.queries,
        status=status,
    )
    if path is None:
        if status == "infeasible":
            info["reason"] = "search space exhausted"
        return None, info
    info["cost"] = int(path[-1].g)
    cells = np.array([state.pos for state in path], dtype=np.int64)  # [T+1, A]
    return tables.to_rowcol(cells), info
