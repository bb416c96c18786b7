"""Random MAPF instances, drawn at every environment reset (Paper IV-A: random maps of a given
size and obstacle density, as in PRIMAL's and PICO's training worlds).

The draw, all in one compiled call driven by the caller's ``np.random.Generator``:
1. exactly ``round(density * H * W)`` obstacle cells, uniformly without replacement;
2. the starts: distinct cells, uniform among the free cells whose connected component has at
   least two cells (a start sealed in a one-cell pocket could never have a goal other than
   itself);
3. the goals, agent by agent: uniform among the cells of its start's component that no earlier
   agent took as a goal, excluding its own start (no trivially solved agents). Goals may lie on
   other agents' starts, as in PRIMAL's worlds.
If fewer than A cells lie in components of two or more cells, the obstacles are redrawn a few
times before giving up with ``ValueError``.
"""

from __future__ import annotations

import numba
import numpy as np

from cramp.distances import _label_components
from cramp.instances.instance import Instance

__all__ = ["random_instance"]

_OBSTACLE_REDRAWS = 8


@numba.njit(cache=True)
def _draw(rng, height: int, width: int, num_obstacles: int, num_agents: int, redraws: int):
    """Return ``(grid, starts, goals, ok)``; ``ok`` is False when every obstacle draw left fewer
    than ``num_agents`` cells in components of two or more cells."""
    num_cells = height * width
    cells = np.arange(num_cells)
    grid = np.zeros((height, width), dtype=np.bool_)
    starts = np.empty((num_agents, 2), dtype=np.int64)
    goals = np.empty((num_agents, 2), dtype=np.int64)
    for _ in range(redraws):
        # Partial Fisher-Yates: the first num_obstacles entries become a uniform sample.
        for i in range(num_obstacles):
            j = rng.integers(i, num_cells)
            cells[i], cells[j] = cells[j], cells[i]
        grid[:, :] = False
        for i in range(num_obstacles):
            grid[cells[i] // width, cells[i] % width] = True
        labels = _label_components(grid).ravel()
        num_components = labels.max() + 1
        sizes = np.zeros(num_components, dtype=np.int64)
        for flat in range(num_cells):
            if labels[flat] >= 0:
                sizes[labels[flat]] += 1
        # Start candidates: free cells in components of at least two cells.
        candidates = np.empty(num_cells, dtype=np.int64)
        num_candidates = 0
        for flat in range(num_cells):
            if labels[flat] >= 0 and sizes[labels[flat]] >= 2:
                candidates[num_candidates] = flat
                num_candidates += 1
        if num_candidates < num_agents:
            continue
        start_flat = np.empty(num_agents, dtype=np.int64)
        for i in range(num_agents):
            j = rng.integers(i, num_candidates)
            candidates[i], candidates[j] = candidates[j], candidates[i]
            start_flat[i] = candidates[i]
        # Each component's cells as one contiguous segment of `pool` (counting sort by label);
        # `taken[c]` cells at the segment's front are already goals.
        offsets = np.zeros(num_components + 1, dtype=np.int64)
        for c in range(num_components):
            offsets[c + 1] = offsets[c] + sizes[c]
        fill = offsets[:-1].copy()
        pool = np.empty(offsets[-1], dtype=np.int64)
        for flat in range(num_cells):
            c = labels[flat]
            if c >= 0:
                pool[fill[c]] = flat
                fill[c] += 1
        taken = np.zeros(num_components, dtype=np.int64)
        last_agent = np.full(num_components, -1, dtype=np.int64)
        goal_flat = np.empty(num_agents, dtype=np.int64)
        for agent in range(num_agents):
            c = labels[start_flat[agent]]
            front = offsets[c] + taken[c]
            remaining = sizes[c] - taken[c]
            pick = front + rng.integers(0, remaining)
            if pool[pick] == start_flat[agent]:
                if remaining > 1:
                    # Uniform over the other remaining cells: skip the start's slot.
                    pick = front + rng.integers(0, remaining - 1)
                    if pool[pick] == start_flat[agent]:
                        pick = front + remaining - 1
                    pool[front], pool[pick] = pool[pick], pool[front]
                    goal_flat[agent] = pool[front]
                else:
                    # Only the own start is left: swap goals with the component's previous agent
                    # (its start differs from this start, and this start was nobody's goal).
                    previous = last_agent[c]
                    goal_flat[agent] = goal_flat[previous]
                    goal_flat[previous] = start_flat[agent]
            else:
                pool[front], pool[pick] = pool[pick], pool[front]
                goal_flat[agent] = pool[front]
            taken[c] += 1
            last_agent[c] = agent
        for agent in range(num_agents):
            starts[agent, 0] = start_flat[agent] // width
            starts[agent, 1] = start_flat[agent] % width
            goals[agent, 0] = goal_flat[agent] // width
            goals[agent, 1] = goal_flat[agent] % width
        return grid, starts, goals, True
    return grid, starts, goals, False


def _map_shape(size: int | tuple[int, int]) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)) and not isinstance(size, bool):
        height = width = int(size)
    else:
        try:
            height, width = (int(v) for v in size)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise ValueError(
                f"size must be an int or a (height, width) pair, got {size!r}"
            ) from None
    if height < 1 or width < 1:
        raise ValueError(f"size must be positive, got height={height}, width={width}")
    return height, width


def random_instance(
    size: int | tuple[int, int],
    density: float,
    num_agents: int,
    rng: np.random.Generator | int,
) -> Instance:
    """Draw a random instance: a ``size`` (int S for S x S, or (H, W)) grid with exactly
    ``round(density * H * W)`` obstacles and ``num_agents`` agents (see the module docstring for
    the distribution). Deterministic given ``rng`` (a Generator, advanced in place, or an int seed).

    Raises ``ValueError`` naming the numbers when the map cannot hold the agents.
    """
    height, width = _map_shape(size)
    if not 0.0 <= float(density) <= 1.0:
        raise ValueError(f"density must be in [0, 1], got {density!r}")
    if isinstance(num_agents, bool) or int(num_agents) != num_agents or num_agents < 1:
        raise ValueError(f"num_agents must be a positive integer, got {num_agents!r}")
    num_agents = int(num_agents)
    generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    num_cells = height * width
    num_obstacles = int(round(float(density) * num_cells))
    num_free = num_cells - num_obstacles
    if num_free < max(num_agents, 2):
        raise ValueError(
            f"a {height}x{width} map at density {density} has {num_free} free cells, "
            f"too few for {num_agents} agents (each needs a start and a different goal)"
        )
    grid, starts, goals, ok = _draw(
        generator, height, width, num_obstacles, num_agents, _OBSTACLE_REDRAWS
    )
    if not ok:
        raise ValueError(
            f"a {height}x{width} map at density {density} ({num_obstacles} obstacles) left fewer "
            f"than {num_agents} cells in components of two or more cells in "
            f"{_OBSTACLE_REDRAWS} draws; lower the density or the number of agents"
        )
    return Instance._unchecked(grid, starts, goals)
