"""Guide paths for LaCAM's PIBT: space utilisation optimisation (SUO).

From Okumura, "Engineering LaCAM*: Towards Real-Time, Large-Scale, and Near-Optimal Multi-Agent
Pathfinding" (AAMAS 2024): before the search, every agent gets a path to its goal, no more than
``margin`` steps longer than its shortest path, chosen to meet the other agents' paths as
rarely as possible. Agents are planned one at a time (random order) by A* over cells, the
step count standing for time, minimising first the collisions with the other agents' current
paths and then the length; passes over all agents repeat while the total collision count
falls. PIBT then prefers, for an agent standing on its guide path, the path's next cell
(`cramp.experts.lacam_pibt`), which spreads the agents over parallel corridors where plain
PIBT would send them all down the same shortest ones. On crowded maps this is what lets LaCAM
through instances whose agents otherwise jam (docs/lacam.md).

Collisions are counted against a table of path visits per (time, cell): a vertex collision per
other agent on the cell at that time, an edge collision when the agent last recorded there
crosses the same edge the other way, and a goal collision for entering the goal of an agent
whose path has ended (it rests there).

The result is a hash table from ``agent * V + cell`` to the next cell of the agent's path,
read by `cramp.experts.lacam_pibt.guide_lookup`.
"""

from __future__ import annotations

import numba
import numpy as np

from cramp.experts.lacam_graph import now
from cramp.experts.pibt import EMPTY, random_next

__all__ = ["guide_paths"]

_NEVER = np.iinfo(np.int32).max
_F_BITS = 20
_ENTRY_BITS = 24


@numba.njit(cache=True)
def _push(keys: np.ndarray, size: int, key: np.int64) -> int:
    k = size
    while k > 0:
        up = (k - 1) >> 1
        if keys[up] <= key:
            break
        keys[k] = keys[up]
        k = up
    keys[k] = key
    return size + 1


@numba.njit(cache=True)
def _pop(keys: np.ndarray, size: int) -> tuple[np.int64, int]:
    top = keys[0]
    size -= 1
    key = keys[size]
    k = 0
    while True:
        child = 2 * k + 1
        if child >= size:
            break
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= key:
            break
        keys[k] = keys[child]
        k = child
    if size > 0:
        keys[k] = key
    return top, size


@numba.njit(cache=True)
def _enroll(agent, path, length, count, last, park, goals, sign) -> None:
    """Add (``sign`` 1) or remove (-1) an agent's path in the visit table."""
    for t in range(length + 1):
        cell = path[t]
        count[t, cell] += sign
        if sign > 0:
            last[t, cell] = agent
        elif last[t, cell] == agent:
            last[t, cell] = EMPTY
    park[goals[agent]] = length if sign > 0 else _NEVER


@numba.njit(cache=True)
def _step_collisions(origin, target, t, count, last, park) -> int:
    """Collisions of a move ``origin`` -> ``target`` from time ``t`` to ``t + 1``."""
    collisions = 0
    if t + 1 < count.shape[0]:
        collisions += count[t + 1, target]
        other = last[t, target]
        if other != EMPTY and last[t + 1, origin] == other:
            collisions += 1  # the other agent crosses the same edge the other way
    if t + 1 > park[target]:
        collisions += 1  # the cell is the goal of an agent resting there by then
    return collisions


@numba.njit(cache=True)
def _plan_one(
    agent, start, goal, bound, neighbors, degree, distance, count, last, park, heap,
    entry_cell, entry_parent, closed, stamp, out_path,
) -> tuple[int, int]:
    """A* over cells for one agent, minimising (collisions, length) with length <= bound.

    Returns ``(length, collisions)``, length -1 when no path within the bound exists; the path
    is written into ``out_path[0..length]``. A cell is closed when first popped, and the
    start cell is never re-entered, so paths are simple.
    """
    entry_mask = (1 << _ENTRY_BITS) - 1
    f_mask = (1 << _F_BITS) - 1
    entries = 1
    entry_cell[0] = start
    entry_parent[0] = -1
    size = _push(heap, 0, np.int64(distance[agent, start]) << _ENTRY_BITS)
    while size > 0:
        key, size = _pop(heap, size)
        entry = int(key & entry_mask)
        cell = entry_cell[entry]
        if closed[cell] == stamp:
            continue
        closed[cell] = stamp
        collisions = int(key >> (_F_BITS + _ENTRY_BITS))
        g = int((key >> _ENTRY_BITS) & f_mask) - distance[agent, cell]
        if cell == goal:
            walk = entry
            for t in range(g, -1, -1):
                out_path[t] = entry_cell[walk]
                walk = entry_parent[walk]
            return g, collisions
        for m in range(degree[cell]):
            nxt = neighbors[cell, m]
            if nxt == start or closed[nxt] == stamp:
                continue
            nf = g + 1 + distance[agent, nxt]
            if nf > bound or entries > entry_mask or size >= heap.shape[0]:
                continue
            nc = collisions + _step_collisions(cell, nxt, g, count, last, park)
            entry_cell[entries] = nxt
            entry_parent[entries] = entry
            key = (np.int64(nc) << (_F_BITS + _ENTRY_BITS)) | (np.int64(nf) << _ENTRY_BITS)
            size = _push(heap, size, key | entries)
            entries += 1
    return -1, 0


@numba.njit(cache=True)
def _table(paths, lengths, num_cells) -> tuple[np.ndarray, np.ndarray]:
    """Hash table ``agent * V + cell`` -> next cell of every path (probing as `guide_lookup`)."""
    total = 0
    for i in range(lengths.shape[0]):
        if lengths[i] > 0:
            total += lengths[i]
    size = 2
    while size < 2 * total:
        size *= 2
    keys = np.full(size, -1, dtype=np.int64)
    values = np.full(size, EMPTY, dtype=np.int32)
    mask = size - 1
    for i in range(lengths.shape[0]):
        for t in range(lengths[i]):
            key = np.int64(i) * num_cells + paths[i, t]
            slot = (key * np.int64(0x9E3779B1)) & mask
            while keys[slot] != -1 and keys[slot] != key:
                slot = (slot + 1) & mask
            keys[slot] = key
            values[slot] = paths[i, t + 1]
    return keys, values


@numba.njit(cache=True)
def guide_paths(
    neighbors: np.ndarray,
    degree: np.ndarray,
    distance: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    margin: int,
    rng: np.ndarray,
    deadline: float,
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Guide paths of every agent: ``(keys, next_cells, passes, collisions)``.

    ``keys`` (int64, -1 = empty slot) and ``next_cells`` (int32) form an open-addressing table
    from ``agent * V + cell`` to the next cell on the agent's path, read by
    `cramp.experts.lacam_pibt.guide_lookup`. Passes repeat while the collision count falls (at
    least two); the paths of the best complete pass are kept. At ``deadline`` the work stops:
    the best complete pass is used or, before the first one is complete, the paths of the
    agents planned so far. ``collisions`` is the count of the pass kept (-1: an incomplete
    one).
    """
    num_agents = starts.shape[0]
    num_cells = neighbors.shape[0]
    longest = 0
    for i in range(num_agents):
        longest = max(longest, distance[i, starts[i]])
    layers = longest + margin + 1
    count = np.zeros((layers, num_cells), dtype=np.int32)
    last = np.full((layers, num_cells), EMPTY, dtype=np.int32)
    park = np.full(num_cells, _NEVER, dtype=np.int32)
    paths = np.empty((num_agents, layers), dtype=np.int32)
    lengths = np.full(num_agents, -1, dtype=np.int32)
    best_paths = np.empty((num_agents, layers), dtype=np.int32)
    best_lengths = np.full(num_agents, -1, dtype=np.int32)
    closed = np.zeros(num_cells, dtype=np.int32)
    heap = np.empty(4 * num_cells + 8, dtype=np.int64)
    entry_cell = np.empty(4 * num_cells + 8, dtype=np.int32)
    entry_parent = np.empty(4 * num_cells + 8, dtype=np.int32)
    out_path = np.empty(layers, dtype=np.int32)
    order = np.arange(num_agents).astype(np.int32)
    stamp = 0
    best = -1
    passes = 0
    while True:
        for k in range(num_agents - 1, 0, -1):
            j = int(random_next(rng) % np.uint64(k + 1))
            order[k], order[j] = order[j], order[k]
        total = 0
        complete = True
        for k in range(num_agents):
            if now() > deadline:
                complete = False
                break
            agent = order[k]
            if lengths[agent] >= 0:
                _enroll(agent, paths[agent], lengths[agent], count, last, park, goals, -1)
            stamp += 1
            length, collisions = _plan_one(
                agent, starts[agent], goals[agent], distance[agent, starts[agent]] + margin,
                neighbors, degree, distance, count, last, park, heap, entry_cell, entry_parent,
                closed, stamp, out_path,
            )
            lengths[agent] = length
            if length >= 0:
                paths[agent, : length + 1] = out_path[: length + 1]
                _enroll(agent, paths[agent], length, count, last, park, goals, 1)
                total += collisions
        if not complete:
            break
        passes += 1
        improved = best < 0 or total < best
        if improved:
            best = total
            best_paths[:] = paths
            best_lengths[:] = lengths
        if total == 0 or (passes >= 2 and not improved):
            break
    if best < 0:
        # Out of time in the first pass: the agents planned so far get their paths.
        keys, values = _table(paths, lengths, num_cells)
        return keys, values, passes, -1
    keys, values = _table(best_paths, best_lengths, num_cells)
    return keys, values, passes, best
