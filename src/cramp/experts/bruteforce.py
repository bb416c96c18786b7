"""A brute-force optimal joint-space planner: the reference that ODrM* is tested against.

Plain A* over full joint configurations (every agent moves at once; all 5^A joint moves are
generated and filtered for vertex and swap conflicts) for the sum-of-costs model of
`cramp.experts.solution` (each agent pays 1 per step until its *last* arrival at its goal).

It encodes that cost differently from ODrM* on purpose, so the two cannot share a mistake: a
state is ``(positions, finished)``, where an agent standing on its goal may declare itself
*finished* (it then never moves again and stops paying). A step costs the number of agents not
finished at its start. Agents that start on their goal may be finished from t = 0. The state
space is finite, so the search also terminates (with "no plan") on unsolvable instances. The
heuristic (sum of BFS distances of unfinished agents) is consistent, so the first goal popped
is optimal. Only for tiny instances (a few agents on a few dozen cells).
"""

from __future__ import annotations

import heapq
import itertools
from typing import Any

import numpy as np

from cramp.contracts import ACTION_DELTA_TUPLES
from cramp.distances import UNREACHABLE, bfs_distance_map

Cells = tuple[tuple[int, int], ...]


def plan_optimal(
    instance: Any, *, max_states: int = 2_000_000
) -> tuple[np.ndarray | None, int | None]:
    """Return ``(paths, optimal sum of costs)`` or ``(None, None)`` when there is no plan.

    Raises ``RuntimeError`` when more than ``max_states`` states were generated (the instance
    is too big for brute force).
    """
    grid = np.asarray(instance.grid, dtype=bool)
    starts: Cells = tuple((int(s[0]), int(s[1])) for s in np.asarray(instance.starts))
    goals: Cells = tuple((int(g[0]), int(g[1])) for g in np.asarray(instance.goals))
    height, width = grid.shape
    num_agents = len(starts)
    dist = [bfs_distance_map(grid, goal) for goal in goals]
    if any(dist[a][starts[a]] == UNREACHABLE for a in range(num_agents)):
        return None, None

    def moves(cell: tuple[int, int]) -> list[tuple[int, int]]:
        out = []
        for d_row, d_col in ACTION_DELTA_TUPLES:
            row, col = cell[0] + d_row, cell[1] + d_col
            if 0 <= row < height and 0 <= col < width and not grid[row, col]:
                out.append((row, col))
        return out

    def heuristic(cells: Cells, finished: tuple[bool, ...]) -> int:
        return sum(int(dist[a][cells[a]]) for a in range(num_agents) if not finished[a])

    def finish_choices(cells: Cells, finished: tuple[bool, ...]):
        """Every way of declaring some unfinished agents on their goals finished."""
        optional = [a for a in range(num_agents) if not finished[a] and cells[a] == goals[a]]
        for chosen in itertools.product((False, True), repeat=len(optional)):
            flags = list(finished)
            for agent, flag in zip(optional, chosen, strict=True):
                flags[agent] = flag
            yield tuple(flags)

    best_g: dict[Any, int] = {}
    parent: dict[Any, Any] = {}
    tie = itertools.count()
    frontier: list = []
    for flags in finish_choices(starts, (False,) * num_agents):
        best_g[(starts, flags)] = 0
        parent[(starts, flags)] = None
        heapq.heappush(frontier, (heuristic(starts, flags), next(tie), 0, (starts, flags)))
    all_finished = (True,) * num_agents
    while frontier:
        _, _, g, state = heapq.heappop(frontier)
        if g != best_g[state]:
            continue
        cells, finished = state
        if finished == all_finished:
            path = []
            walk = state
            while walk is not None:
                path.append(walk[0])
                walk = parent[walk]
            return np.array(path[::-1], dtype=np.int64), g
        cost = num_agents - sum(finished)
        options = [[c] if finished[a] else moves(c) for a, c in enumerate(cells)]
        for new in _joint_moves(cells, options):
            for flags in finish_choices(new, finished):
                succ = (new, flags)
                new_g = g + cost
                if new_g < best_g.get(succ, new_g + 1):
                    best_g[succ] = new_g
                    parent[succ] = state
                    if len(best_g) > max_states:
                        raise RuntimeError(f"brute force: more than {max_states} states")
                    heapq.heappush(
                        frontier, (new_g + heuristic(new, flags), next(tie), new_g, succ)
                    )
    return None, None


def _joint_moves(cells: Cells, options: list[list[tuple[int, int]]]):
    """All conflict-free joint successors (vertex and swap conflicts removed)."""
    count_agents = len(cells)
    for new in itertools.product(*options):
        if len(set(new)) < count_agents:
            continue  # vertex conflict
        if any(
            new[i] == cells[j] and new[j] == cells[i]
            for i in range(count_agents)
            for j in range(i + 1, count_agents)
        ):
            continue  # swap conflict
        yield new
