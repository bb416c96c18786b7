"""Blocking labels: is an agent forcing a visible agent into a long detour? (Paper III-B.)

PRIMAL's rule with the paper's threshold, on post-step positions. Ego agent i is blocking iff for
some other agent j inside i's ``fov`` x ``fov`` window, on the map where the static obstacles and
the *other* agents inside i's window (all but i and j) are obstacles, adding i's cell as an
obstacle

- makes j's shortest path to its goal at least ``threshold`` steps longer, or
- cuts it off (j's goal reachable without i, unreachable with i).

Pairs where j's goal is unreachable even without i (e.g. another visible agent stands on it) are
not blocking. `blocking_labels_reference` is the literal rule (two full searches per pair).

`blocking_labels` gives exactly the same labels with bounded work per pair. Notation for one
pair: e = the ego's cell, s / g = j's cell / goal, W = the map of the rule (static obstacles and
the visible agents but i and j), ``before`` / ``after`` = j's shortest path length in W / in W
with e blocked, ``through`` = the shortest length through e. ``before = min(after, through)``,
so the pair is blocking iff ``through`` is finite and ``after >= through + threshold``.

1. *Ring test* (no search, most agents stop here). With the visible agents as obstacles, a
   shortest path of j through e enters and leaves e through two of its free neighbours
   ("exits"). If every two exits are joined around e within ``threshold + 1`` steps along the
   ring of the 8 cells around e (a 256-entry table of the ring's free cells), going around
   costs less than ``threshold`` extra steps, so no j that is not next to e is blocked; with
   fewer than two exits no path crosses e at all. A j next to e, whose shortest path through e
   starts with the step onto it, is cleared the same way from its own cell (second table). A j
   whose goal *is* e and that could reach it is always blocked.
2. *Ego flood.* For the remaining pairs, one BFS from e over W's free cells (all visible agents
   obstacles, their cells reached but not entered), capped at `FLOOD_CELLS` cells, gives j's
   exact distance to e and e's exact distance to g when it reaches them, and proves ``through``
   infinite when it ends before meeting s or g (e is then closed in by agents and walls).
3. *Bounded A\\*.* The static distance map to j's goal ``h`` (one BFS per agent and episode,
   made when first needed) is an exact heuristic away from the agents: a cell with ``h`` below
   the least ``h`` of any visible obstacle ("band") reaches g along a static shortest path that
   meets no agent, so the search stops there with the exact length, and it only ever explores
   a thin band around j's static route near the window. First a greedy walk down ``h``
   (success: ``after`` is the static length, nothing longer), then a search of the map with e
   blocked for a path shorter than ``bound + threshold`` (``bound`` = ``through`` or a lower
   bound of it): found means not blocking. If that search exhausts j's side instead, there is
   no way at all with e blocked: without e touching that side j is cut off with e free as well
   (not blocking), with it j is blocked iff e reaches g (the flood may know; else one search
   from e). If it stops at the length bound, a search for ``before`` and, if needed, one more
   bounded search decide. Unbounded searches run a BFS from g alongside once they have grown,
   so a goal closed in by agents is proven unreachable quickly.
4. *Reuse.* With a `BlockingCache` (the env keeps one), the distance maps live as long as the
   env's map and goals do, and an agent whose view (own cell, the visible agents and their
   cells) is the one of its last evaluated step gets its last label back: for a given map,
   goals and rules the label is a function of the view alone.
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from cramp.contracts import MOVE_DELTA_TUPLES
from cramp.envs.indexing import unsigned as _u

__all__ = ["FLOOD_CELLS", "VIEW_SLOTS", "BlockingCache", "blocking_labels",
           "blocking_labels_reference"]

FLOOD_CELLS = 64
"""Cells the BFS from the ego's cell (step 2) may expand before it gives up (then the pairs are
decided by the searches alone)."""

VIEW_SLOTS = 32
"""Visible agents a `BlockingCache` remembers per agent for label reuse (more: not reused)."""

# Ring of the 8 cells around the ego in cyclic order (each 4-adjacent to the next): 0 up-left,
# 1 up, 2 up-right, 3 right, 4 down-right, 5 down, 6 down-left, 7 left. The orthogonal
# neighbours up, right, down, left are ring cells 1, 3, 5, 7.
_RING_DR = np.array([-1, -1, -1, 0, 1, 1, 1, 0], dtype=np.int64)
_RING_DC = np.array([-1, 0, 1, 1, 1, 0, -1, -1], dtype=np.int64)
_ORTH_DR = np.array([-1, 0, 1, 0], dtype=np.int64)
_ORTH_DC = np.array([0, 1, 0, -1], dtype=np.int64)

# Cell states of the labeller's bordered map.
_FREE = 0
_WALL = 1
_AGENT = 2
_NEVER = 1 << 40
_EXHAUST_AFTER = 24  # A* cells before an unbounded search also runs its BFS from the goal


def _ring_arc(free: list[bool], a: int, b: int) -> int:
    """Steps from ring cell a to ring cell b along free ring cells (either way), or -1."""
    best = -1
    for direction in (1, -1):
        p, steps = a, 0
        while p != b:
            p = (p + direction) % 8
            steps += 1
            if not free[p]:
                steps = -1
                break
        if steps >= 0 and (best < 0 or steps < best):
            best = steps
    return best


@functools.lru_cache(maxsize=32)
def ring_tables(limit: int) -> tuple[np.ndarray, np.ndarray]:
    """Step 1's tables for detours of at most ``limit`` steps, indexed by the 8-bit set of free
    ring cells: ``far[mask]`` (every two free orthogonal neighbours are joined along the ring
    within ``limit`` steps, or fewer than two are free) and ``adjacent[mask, k]`` (orthogonal
    neighbour k = up, right, down, left is free and joined to every other free one)."""
    far = np.zeros(256, dtype=np.bool_)
    adjacent = np.zeros((256, 4), dtype=np.bool_)
    for mask in range(256):
        free = [bool((mask >> p) & 1) for p in range(8)]
        orth = [p for p in (1, 3, 5, 7) if free[p]]
        far[mask] = all(0 <= _ring_arc(free, a, b) <= limit
                        for x, a in enumerate(orth) for b in orth[x + 1:])
        for k in range(4):
            p = 2 * k + 1
            adjacent[mask, k] = free[p] and all(
                0 <= _ring_arc(free, p, q) <= limit for q in orth if q != p)
    far.setflags(write=False)
    adjacent.setflags(write=False)
    return far, adjacent


@functools.lru_cache(maxsize=8)
def _window_order(fov: int) -> np.ndarray:
    """Window cells ``wr * fov + wc`` nearest the ego first (squared distance, then index):
    agents next to the ego are the likeliest to be blocked, and a positive label ends the scan."""
    half = fov // 2
    rows, cols = np.divmod(np.arange(fov * fov, dtype=np.int64), fov)
    order = np.argsort((rows - half) ** 2 + (cols - half) ** 2, kind="stable").astype(np.int64)
    order.setflags(write=False)
    return order


class BlockingCache:
    """What the labeller keeps between calls for one batch (the env owns one).

    - ``maps``: the static distance map to each agent's goal on the bordered map (``uint16``,
      or ``int32`` for maps of 65,535 cells or more), made when first needed; ``ready[b, j]``.
    - the last evaluated view and label of every agent, for step 4 (reuse).
    - scratch arrays and their stamp counters (so no per-call clearing).

    Everything of env b is tied to its map and goals. `blocking_labels` compares both with the
    ones it stored and drops what is stale (a few microseconds); `invalidate` does it
    explicitly (the env calls it when envs start new episodes). A cache built for another batch
    or buffer size is rejected.
    """

    def __init__(self, num_envs: int, num_agents: int, height: int, width: int) -> None:
        self.shape = (int(num_envs), int(num_agents), int(height), int(width))
        cells = (height + 2) * (width + 2)
        dtype = np.uint16 if cells < np.iinfo(np.uint16).max else np.int32
        # np.empty: pages of maps that are never made are never touched (no memory used).
        self.maps = np.empty((num_envs, num_agents, cells), dtype=dtype)
        self.ready = np.zeros((num_envs, num_agents), dtype=np.bool_)
        self.inf = int(np.iinfo(dtype).max)
        self.goals = np.full((num_envs, num_agents, 2), -1, dtype=np.int64)
        # The maps the stored data belongs to (env b's map and its size).
        self.obstacles = np.zeros((num_envs, height, width), dtype=np.bool_)
        self.sizes = np.full((num_envs, 2), -1, dtype=np.int64)
        self.rules = (-1, -1)  # (fov, threshold) of the stored labels
        self.view_len = np.full((num_envs, num_agents), -1, dtype=np.int64)
        self.view_ego = np.zeros((num_envs, num_agents), dtype=np.int64)
        self.view_keys = np.zeros((num_envs, num_agents, VIEW_SLOTS), dtype=np.int64)
        self.view_label = np.zeros((num_envs, num_agents), dtype=np.float32)
        self.seen = np.zeros(cells, dtype=np.int64)
        self.back_stamp = np.zeros(cells, dtype=np.int64)
        self.flood_stamp = np.zeros(cells, dtype=np.int64)
        self.flood_dist = np.zeros(cells, dtype=np.int64)
        # counters: search base (seen / back_stamp), flood tag.
        self.counters = np.ones(2, dtype=np.int64)

    def invalidate(self, envs: np.ndarray | None = None) -> None:
        """Forget maps and views of the envs in ``envs`` (bool ``[B]``; all when None)."""
        if envs is None:
            envs = np.ones(self.shape[0], dtype=np.bool_)
        envs = np.asarray(envs, dtype=np.bool_)
        self.ready[envs] = False
        self.view_len[envs] = -1

    def _check(self, obstacles: np.ndarray, heights: np.ndarray, widths: np.ndarray,
               goals: np.ndarray, fov: int, threshold: int) -> None:
        """Drop whatever no longer matches the call: another map (obstacles or size) or other
        goals for an env, other rules for the stored labels."""
        shape = (goals.shape[0], goals.shape[1], obstacles.shape[1], obstacles.shape[2])
        if shape != self.shape:
            raise ValueError(f"BlockingCache built for [B, A, H, W] = {list(self.shape)}, "
                             f"called with {list(shape)}")
        if (fov, threshold) != self.rules:
            self.view_len[...] = -1
            self.rules = (fov, threshold)
        sizes = np.stack([heights, widths], axis=1)
        new_map = (self.sizes != sizes).any(axis=1) | (self.obstacles != obstacles).any(axis=(1, 2))
        if new_map.any():
            self.invalidate(new_map)
            self.obstacles[new_map] = obstacles[new_map]
            self.sizes[new_map] = sizes[new_map]
        changed = (self.goals != goals).any(axis=-1)
        if changed.any():  # a map belongs to one goal; a view's label to one set of goals
            self.ready[changed] = False
            self.view_len[changed.any(axis=1)] = -1
            self.goals[...] = goals


@numba.njit(cache=True, boundscheck=False)
def _fill_goal_distance(cell_state, steps, goal, h, inf, queue) -> None:
    """Static BFS distance to ``goal`` of every bordered cell (walls only; ``inf`` where the goal
    cannot be reached). Moves are reversible, so it is the BFS from the goal."""
    for k in range(h.shape[0]):
        h[_u(k)] = inf
    if cell_state[goal] == _WALL:
        return
    h[goal] = 0
    queue[0] = goal
    head = 0
    tail = 1
    while head < tail:
        u = queue[_u(head)]
        head += 1
        level = h[_u(u)] + 1
        for step in steps:
            v = u + step
            if cell_state[_u(v)] == _WALL or h[_u(v)] != inf:
                continue
            h[_u(v)] = level
            queue[_u(tail)] = v
            tail += 1


@numba.njit(cache=True, boundscheck=False)
def _ego_flood(cell_state, steps, ego, budget, dist, stamp, tag, queue):
    """Step 2: BFS from the ego's cell over free cells; the visible agents' cells it meets get
    their distance but are not entered. Returns ``(exhausted, level)``: whether it ran out of
    cells within ``budget`` expansions, and the distance of the last cell it expanded (any cell
    it did not reach is farther than that)."""
    stamp[ego] = tag
    dist[ego] = 0
    queue[0] = ego
    head = 0
    tail = 1
    level = 0
    while head < tail:
        if head >= budget:
            return False, level
        u = queue[_u(head)]
        head += 1
        level = dist[_u(u)]
        for step in steps:
            v = u + step
            state = cell_state[_u(v)]
            if state == _WALL or stamp[_u(v)] == tag:
                continue
            stamp[_u(v)] = tag
            dist[_u(v)] = level + 1
            if state == _FREE:
                queue[_u(tail)] = v
                tail += 1
    return True, level


@numba.njit(cache=True, boundscheck=False)
def _search(cell_state, steps, h, start, goal, band, cutoff, exhaust, seen, base, cur, nxt,
            back_stamp, back_queue) -> int:
    """Shortest path length from ``start`` to ``goal`` over free cells (state 0), or -1 if
    there is none (the start's side was explored to the end), or -2 if none is at most
    ``cutoff`` long.

    A* with ``h`` (static distance to the goal; consistent): on a grid f = g + h grows by 0 or
    2 per step, so the open list is two stacks (f and f + 2; depth first within f, which walks
    straight down free static routes). ``seen[v] = base + f`` of the best visit. A cell with
    ``h < band`` ends the search with its exact length f (``band`` = the least ``h`` of any
    non-free, non-wall cell). With ``exhaust``, a BFS from the goal advances one cell per A*
    cell once the A* has expanded `_EXHAUST_AFTER` cells (most searches end before that) and
    ends the search (-1) as soon as the goal's side turns out not to hold the start.
    """
    level = np.int64(h[start])
    if level < band:
        return int(level)
    if level > cutoff:
        return -2
    seen[start] = base + level
    cur[0] = start
    size_cur = 1
    size_nxt = 0
    back_active = exhaust
    back_head = 0
    back_tail = 0
    if exhaust:
        back_stamp[goal] = base
        back_queue[0] = goal
        back_tail = 1
    expanded = 0
    while True:
        f = base + level
        while size_cur > 0:
            size_cur -= 1
            u = cur[_u(size_cur)]
            if seen[_u(u)] != f:
                continue  # reached again with a lower f and expanded there
            expanded += 1
            hu = h[_u(u)]
            if hu < band:
                return int(level)
            for step in steps:
                v = u + step
                toward = h[_u(v)] < hu
                fv = f if toward else f + 2
                sv = seen[_u(v)]
                if cell_state[_u(v)] != _FREE or (base <= sv <= fv):
                    continue
                seen[_u(v)] = fv
                # Branch-free push onto the stack of its f.
                cur[_u(size_cur)] = v
                nxt[_u(size_nxt)] = v
                size_cur += toward
                size_nxt += not toward
            if back_active and expanded > _EXHAUST_AFTER:
                if back_head == back_tail:
                    return -1  # the goal's whole side is explored: the start is not on it
                w = back_queue[_u(back_head)]
                back_head += 1
                for step in steps:
                    v = w + step
                    if cell_state[_u(v)] != _FREE or back_stamp[_u(v)] == base:
                        continue
                    if v == start:
                        back_active = False
                        break
                    back_stamp[_u(v)] = base
                    back_queue[_u(back_tail)] = v
                    back_tail += 1
        if size_nxt == 0:
            return -1
        level += 2
        if level > cutoff:
            return -2
        cur, nxt = nxt, cur
        size_cur = size_nxt
        size_nxt = 0


@numba.njit(cache=True, boundscheck=False)
def _blocking_kernel(obstacles, heights, widths, positions, goals, occupancy, margin, fov,
                     threshold, ego_mask, far_ok, adjacent_ok, window_order, budget, maps, ready,
                     inf, view_len, view_ego, view_keys, view_label, seen, back_stamp,
                     flood_stamp, flood_dist, counters, out) -> None:
    num_envs, num_agents = positions.shape[0], positions.shape[1]
    width = obstacles.shape[2] + 2  # bordered map: cell (r, c) is (r + 1) * width + c + 1
    cells = (obstacles.shape[1] + 2) * width
    padded_width = occupancy.shape[2]
    half = fov // 2
    plane = fov * fov
    slots = view_keys.shape[2]
    steps = (-width, width, -1, 1)
    orth = (-width, 1, width, -1)  # up, right, down, left: ring cells 1, 3, 5, 7
    orth_padded = (-padded_width, 1, padded_width, -1)
    ring_cell = np.empty(8, dtype=np.int64)
    ring_seen = np.empty(8, dtype=np.bool_)  # inside the window (always, for fov >= 3)
    for p in range(8):
        ring_cell[p] = _RING_DR[p] * width + _RING_DC[p]
        ring_seen[p] = (-half <= _RING_DR[p] <= fov - half - 1) and (
            -half <= _RING_DC[p] <= fov - half - 1)
    window_padded = np.empty(plane, dtype=np.int64)  # window cells, nearest first
    for p in range(plane):
        wr = window_order[p] // fov - half
        wc = window_order[p] - (wr + half) * fov - half
        window_padded[p] = wr * padded_width + wc
    cell_state = np.empty(cells, dtype=np.uint8)
    queue = np.empty(cells, dtype=np.int64)
    other = np.empty(cells, dtype=np.int64)
    back_queue = np.empty(cells, dtype=np.int64)
    goal_head = np.full(cells, -1, dtype=np.int64)
    goal_next = np.empty(num_agents, dtype=np.int64)
    visible = np.empty(plane + 1, dtype=np.int64)
    base = counters[0]
    span = 2 * cells + 4  # f of any search is below 2 * cells
    tag = counters[1]
    for b in range(num_envs):
        height = heights[b]
        cell_state[: (height + 2) * width] = _WALL
        for r in range(height):
            for c in range(widths[b]):
                cell_state[(r + 1) * width + c + 1] = _WALL if obstacles[b, r, c] else _FREE
        occ = occupancy[b].reshape(-1)
        for j in range(num_agents):  # agents by goal cell
            g = (goals[b, j, 0] + 1) * width + goals[b, j, 1] + 1
            goal_next[j] = goal_head[g]
            goal_head[g] = j
        for i in range(num_agents):
            if not ego_mask[b, i]:
                continue
            row = positions[b, i, 0]
            col = positions[b, i, 1]
            here = (row + margin) * padded_width + col + margin
            ego = (row + 1) * width + col + 1
            # -- 1. ring test ----------------------------------------------------------------
            ring = 0
            for p in range(8):
                n = ego + ring_cell[p]
                if cell_state[n] == _FREE and (occ[here + _RING_DR[p] * padded_width
                                                   + _RING_DC[p]] < 0 or not ring_seen[p]):
                    ring |= 1 << p
            need = not far_ok[ring]
            label = False
            for k in range(4):
                if not ring_seen[2 * k + 1]:
                    continue
                j = occ[here + orth_padded[k]]
                if j < 0:
                    continue
                g = (goals[b, j, 0] + 1) * width + goals[b, j, 1] + 1
                if g == ego + orth[k]:
                    continue  # on its goal: no path to lengthen
                if g == ego:
                    label = True  # one step from its goal, which the ego takes
                    break
                if not adjacent_ok[ring | (1 << (2 * k + 1)), k]:
                    need = True
            if label:
                out[b, i] = 1.0
                continue
            k = goal_head[ego]
            while k >= 0 and not need:
                if k != i:
                    dr = positions[b, k, 0] - row
                    dc = positions[b, k, 1] - col
                    need = -half <= dr < fov - half and -half <= dc < fov - half
                k = goal_next[k]
            if not need:
                continue
            # -- the view: visible agents, nearest first, marked as obstacles -------------------
            count = 0
            for p in range(plane):
                # Branch-free compaction (the write always happens; hits are unpredictable).
                j = occ[here + window_padded[p]]
                visible[count] = j
                count += (j >= 0) & (j != i)
            if view_len[b, i] == count and view_ego[b, i] == ego:
                same = True
                for n in range(count):
                    j = visible[n]
                    key = ((positions[b, j, 0] + 1) * width + positions[b, j, 1] + 1) \
                        * num_agents + j
                    if view_keys[b, i, n] != key:
                        same = False
                        break
                if same:  # -- 4. reuse ------------------------------------------------------
                    out[b, i] = view_label[b, i]
                    continue
            for n in range(count):
                j = visible[n]
                cell_state[(positions[b, j, 0] + 1) * width + positions[b, j, 1] + 1] = _AGENT
            flooded = False
            exhausted = False
            flood_level = 0
            for n in range(count):
                j = visible[n]
                jr = positions[b, j, 0]
                jc = positions[b, j, 1]
                start = (jr + 1) * width + jc + 1
                goal = (goals[b, j, 0] + 1) * width + goals[b, j, 1] + 1
                if goal == start:
                    continue
                manhattan = abs(jr - row) + abs(jc - col)
                if goal == ego:
                    if manhattan == 1:
                        label = True
                        break
                elif manhattan == 1:
                    k = 0
                    while ego + orth[k] != start:
                        k += 1
                    if adjacent_ok[ring | (1 << (2 * k + 1)), k]:
                        continue
                elif far_ok[ring]:
                    continue
                if goal != ego and cell_state[goal] == _AGENT:
                    continue  # another visible agent stands on j's goal
                # -- 2. ego flood (once per ego) ----------------------------------------------
                if not flooded:
                    tag += 1
                    exhausted, flood_level = _ego_flood(cell_state, steps, ego, budget,
                                                        flood_dist, flood_stamp, tag, queue)
                    flooded = True
                s_found = flood_stamp[start] == tag
                g_found = flood_stamp[goal] == tag and cell_state[goal] == _FREE
                if goal == ego:
                    if s_found:
                        label = True  # j reaches e, which the ego takes
                        break
                    if exhausted:
                        continue
                through = -1
                lower = flood_dist[start] if s_found else max(manhattan, flood_level + 1)
                if exhausted:
                    if not (s_found and g_found):
                        continue  # e is closed in without s or without g: through infinite
                    through = flood_dist[start] + flood_dist[goal]
                elif g_found:
                    lower += flood_dist[goal]
                    if s_found:
                        through = lower
                # -- 3. bounded searches on j's static distance map ---------------------------
                if not ready[b, j]:
                    _fill_goal_distance(cell_state, steps, goal, maps[b, j], inf, queue)
                    ready[b, j] = True
                h = maps[b, j]
                if h[start] == inf:
                    continue  # statically cut off from its goal
                band = _NEVER
                for m in range(count):
                    k = visible[m]
                    if k != j:
                        cell = (positions[b, k, 0] + 1) * width + positions[b, k, 1] + 1
                        if h[cell] < band:
                            band = h[cell]
                cell_state[start] = _FREE
                if goal == ego:
                    base += span
                    before = _search(cell_state, steps, h, start, goal, band, _NEVER, True,
                                     seen, base, queue, other, back_stamp, back_queue)
                    cell_state[start] = _AGENT
                    if before >= 0:
                        label = True
                        break
                    continue
                band_after = min(np.int64(band), np.int64(h[ego]))
                if through >= 0:
                    bound = through
                elif g_found:
                    bound = max(np.int64(h[start]), lower)
                else:
                    bound = max(np.int64(h[start]), lower + np.int64(h[ego]))
                cell_state[ego] = _WALL
                # A greedy walk down h (it never comes back, so it needs no bookkeeping).
                u = start
                hu = np.int64(h[u])
                while hu >= band_after:
                    moved = False
                    for step in steps:
                        v = u + step
                        if cell_state[v] == _FREE and h[v] < hu:
                            u = v
                            hu = np.int64(h[v])
                            moved = True
                            break
                    if not moved:
                        break
                hit = False
                if hu >= band_after:
                    base += span
                    after = _search(cell_state, steps, h, start, goal, band_after,
                                    bound + threshold - 1, False,
                                    seen, base, queue, other, back_stamp, back_queue)
                    if after == -1:
                        # No way at all with e blocked (j's side explored to the end). If e
                        # does not touch that side, j is cut off with e free as well; else j is
                        # blocked iff e reaches g (the way through e is then the only one).
                        touched = False
                        for step in steps:
                            if seen[ego + step] >= base:
                                touched = True
                        if touched:
                            if through >= 0 or g_found:
                                hit = True
                            elif h[ego] != inf:
                                cell_state[ego] = _FREE
                                base += span
                                hit = _search(cell_state, steps, h, ego, goal, band, _NEVER,
                                              True, seen, base, queue, other, back_stamp,
                                              back_queue) >= 0
                    elif after == -2:
                        if through >= 0:
                            hit = True
                        else:
                            cell_state[ego] = _FREE
                            base += span
                            before = _search(cell_state, steps, h, start, goal, band, _NEVER,
                                             True, seen, base, queue, other, back_stamp,
                                             back_queue)
                            if before >= 0:
                                if before <= bound:
                                    hit = True
                                else:
                                    cell_state[ego] = _WALL
                                    base += span
                                    after = _search(cell_state, steps, h, start, goal,
                                                    band_after, before + threshold - 1, False,
                                                    seen, base, queue, other, back_stamp,
                                                    back_queue)
                                    hit = after < 0
                cell_state[ego] = _FREE
                cell_state[start] = _AGENT
                if hit:
                    label = True
                    break
            for n in range(count):
                j = visible[n]
                cell_state[(positions[b, j, 0] + 1) * width + positions[b, j, 1] + 1] = _FREE
            if label:
                out[b, i] = 1.0
            if count <= slots:
                view_len[b, i] = count
                view_ego[b, i] = ego
                view_label[b, i] = out[b, i]
                for n in range(count):
                    j = visible[n]
                    view_keys[b, i, n] = ((positions[b, j, 0] + 1) * width
                                          + positions[b, j, 1] + 1) * num_agents + j
            else:
                view_len[b, i] = -1
        for j in range(num_agents):
            goal_head[(goals[b, j, 0] + 1) * width + goals[b, j, 1] + 1] = -1
    counters[0] = base
    counters[1] = tag


def blocking_labels(
    obstacles: np.ndarray,
    heights: np.ndarray,
    widths: np.ndarray,
    positions: np.ndarray,
    goals: np.ndarray,
    occupancy: np.ndarray,
    margin: int,
    fov: int,
    threshold: int,
    ego_mask: np.ndarray,
    cache: BlockingCache | None = None,
) -> np.ndarray:
    """Blocking label of every agent, ``float32[B, A]`` (1 blocking, 0 not or not evaluated).

    ``obstacles bool[B, H, W]`` with env b's map in ``[:heights[b], :widths[b]]``; ``occupancy``
    the padded agent-index map of `observe.pad_world` with its ``margin`` (at least ``fov``);
    ``positions`` / ``goals int64[B, A, 2]``; ``ego_mask bool[B, A]`` selects the agents to label
    (all of them for the paper's rule, those on their goal for PRIMAL's). ``cache`` (a
    `BlockingCache` for this batch) keeps goal-distance maps and views between calls; without
    one everything is made for this call only.
    """
    obstacles = np.ascontiguousarray(obstacles, dtype=np.bool_)
    positions = np.ascontiguousarray(positions, dtype=np.int64)
    goals = np.ascontiguousarray(goals, dtype=np.int64)
    if int(margin) < int(fov):
        raise ValueError(f"margin ({margin}) must be at least fov ({fov})")
    if cache is None:
        cache = BlockingCache(goals.shape[0], goals.shape[1], obstacles.shape[1],
                              obstacles.shape[2])
    heights = np.ascontiguousarray(heights, dtype=np.int64)
    widths = np.ascontiguousarray(widths, dtype=np.int64)
    cache._check(obstacles, heights, widths, goals, int(fov), int(threshold))
    far_ok, adjacent_ok = ring_tables(int(threshold) + 1)
    out = np.zeros(positions.shape[:2], dtype=np.float32)
    _blocking_kernel(
        obstacles, heights, widths, positions, goals, np.ascontiguousarray(occupancy),
        int(margin), int(fov), int(threshold), np.ascontiguousarray(ego_mask, dtype=np.bool_),
        far_ok, adjacent_ok,
        _window_order(int(fov)), FLOOD_CELLS, cache.maps, cache.ready, cache.inf,
        cache.view_len, cache.view_ego, cache.view_keys, cache.view_label, cache.seen,
        cache.back_stamp, cache.flood_stamp, cache.flood_dist, cache.counters, out,
    )
    return out


def _reference_distance(grid: np.ndarray, source: tuple[int, int], target: tuple[int, int]) -> int:
    """Plain full BFS distance (or -1), for `blocking_labels_reference`."""
    height, width = grid.shape
    if grid[source]:
        return -1
    dist = {source: 0}
    frontier = [source]
    while frontier:
        nxt = []
        for r, c in frontier:
            for dr, dc in MOVE_DELTA_TUPLES:
                cell = (r + dr, c + dc)
                if 0 <= cell[0] < height and 0 <= cell[1] < width and not grid[cell]:
                    if cell not in dist:
                        dist[cell] = dist[(r, c)] + 1
                        nxt.append(cell)
        frontier = nxt
    return dist.get(target, -1)


def blocking_labels_reference(
    grid: np.ndarray,
    positions: np.ndarray,
    goals: np.ndarray,
    fov: int,
    threshold: int,
    ego_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Slow, literal single-env version of the rule (two full searches per pair), for tests.

    ``grid bool[H, W]`` (the map, no padding), ``positions`` / ``goals int64[A, 2]``.
    """
    num_agents = len(positions)
    half = fov // 2
    labels = np.zeros(num_agents, dtype=np.float32)
    for i in range(num_agents):
        if ego_mask is not None and not ego_mask[i]:
            continue
        row, col = (int(v) for v in positions[i])
        inside = [
            j for j in range(num_agents)
            if j != i
            and row - half <= positions[j][0] < row - half + fov
            and col - half <= positions[j][1] < col - half + fov
        ]
        for j in inside:
            world = grid.copy()
            for k in inside:
                if k != j:
                    world[tuple(positions[k])] = True
            start = (int(positions[j][0]), int(positions[j][1]))
            goal = (int(goals[j][0]), int(goals[j][1]))
            before = _reference_distance(world, goal, start)
            world[row, col] = True
            after = _reference_distance(world, goal, start)
            if before >= 0 and (after < 0 or after - before >= threshold):
                labels[i] = 1.0
                break
    return labels
