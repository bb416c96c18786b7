"""Blocking labels: is an agent forcing a visible agent into a long detour? (Paper III-B.)

PRIMAL's rule with the paper's threshold, on post-step positions. Ego agent i is blocking iff for
some other agent j inside i's ``fov`` x ``fov`` window, on the map where the static obstacles and
the *other* agents inside i's window (all but i and j) are obstacles, adding i's cell as an
obstacle

- makes j's shortest path to its goal at least ``threshold`` steps longer, or
- cuts it off (j's goal reachable without i, unreachable with i).

Pairs where j's goal is unreachable even without i (e.g. another visible agent stands on it) are
not blocking. The label is exact; these exact shortcuts keep it affordable:

1. *Local detours.* A shortest path of j through i's cell enters and leaves it through two of its
   free neighbours ("exits"). If every pair of exits is joined within ``threshold + 1`` steps
   around the cell, going around costs j less than ``threshold`` extra steps; with fewer than two
   exits no shortest path crosses the cell. An agent next to i (whose path may start with the
   step onto the cell) is cleared the same way from its own cell.
2. *Exit maps.* Otherwise one BFS from each exit (i's cell and all visible agents blocked),
   shared by every j of this ego, gives j's shortest length *through* the cell and an upper bound
   of its length *around* it (via one exit); if around < through + threshold, j is not blocked.
3. Only then one BFS from j's goal with the cell blocked runs, stopped once it passes
   ``through + threshold``.

`blocking_labels_reference` is the literal rule (two full searches per pair) for the tests.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["blocking_labels", "blocking_labels_reference"]


@numba.njit(cache=True, inline="always")
def _u(index: int) -> np.uint64:
    """A (non-negative) index as unsigned, so numba skips its negative-index wrap-around."""
    return np.uint64(index)


@numba.njit(cache=True, boundscheck=False)
def _bfs_from_goal(
    blocked: np.ndarray,
    width: int,
    goal: int,
    target: int,
    stop_level: int,
    dist: np.ndarray,
    stamp: np.ndarray,
    mark: int,
    queue: np.ndarray,
) -> int:
    """BFS over unblocked cells from ``goal`` until ``target`` is found; returns its distance.

    Cells are flat indices of the bordered map (``width`` = map width + 2, the one-cell border
    blocked), so the four neighbours are ``±1`` and ``±width`` with no bounds checks.
    Cells found carry ``stamp == mark`` and their distance in ``dist``. Returns -1 when the
    target cannot be reached (``target = -1`` explores the whole component), and -2 when the
    search reached ``stop_level`` (every cell closer than ``stop_level`` found, the target not
    among them). ``stop_level < 0`` means no limit.
    """
    if blocked[goal]:
        return -1
    stamp[goal] = mark
    dist[goal] = 0
    if goal == target:
        return 0
    queue[0] = goal
    head = 0
    tail = 1
    steps = (-width, width, -1, 1)
    while head < tail:
        flat = queue[_u(head)]
        head += 1
        level = dist[_u(flat)] + 1
        if stop_level >= 0 and level >= stop_level:
            return -2
        for step in steps:
            nxt = flat + step
            if blocked[_u(nxt)] or stamp[_u(nxt)] == mark:
                continue
            stamp[_u(nxt)] = mark
            dist[_u(nxt)] = level
            if nxt == target:
                return level
            queue[_u(tail)] = nxt
            tail += 1
    return -1


@numba.njit(cache=True, boundscheck=False)
def _local_reach(
    blocked: np.ndarray,
    width: int,
    source: int,
    targets: np.ndarray,
    first: int,
    count: int,
    limit: int,
    dist: np.ndarray,
    stamp: np.ndarray,
    mark: int,
    queue: np.ndarray,
) -> int:
    """Largest BFS distance from ``source`` to ``targets[first:count]`` over unblocked cells
    of the bordered map, or -1 if one of them is more than ``limit`` steps away (the search
    stops there)."""
    remaining = count - first
    if remaining <= 0:
        return 0
    stamp[source] = mark
    dist[source] = 0
    queue[0] = source
    head = 0
    tail = 1
    steps = (-width, width, -1, 1)
    while head < tail:
        flat = queue[_u(head)]
        head += 1
        level = dist[_u(flat)] + 1
        if level > limit:
            return -1
        for step in steps:
            nxt = flat + step
            if blocked[_u(nxt)] or stamp[_u(nxt)] == mark:
                continue
            stamp[_u(nxt)] = mark
            dist[_u(nxt)] = level
            for t in range(first, count):
                if targets[t] == nxt:
                    remaining -= 1
            if remaining == 0:
                return level
            queue[_u(tail)] = nxt
            tail += 1
    return -1


@numba.njit(cache=True, boundscheck=False)
def _through_and_around(
    width: int,
    start: int,
    goal: int,
    adjacent: bool,
    num_exits: int,
    exit_dist: np.ndarray,
    exit_stamp: np.ndarray,
    exit_mark: np.ndarray,
) -> tuple[int, int]:
    """From the exit maps (BFS from each exit, ego cell and all visible agents blocked):
    ``through`` = j's shortest path length via the ego's cell, and ``around`` = an upper bound
    of its length avoiding the cell (a path via one exit). -1 = no such path.

    j's own cell is an obstacle in the maps, which is harmless: it is an endpoint, and a
    shortest path never comes back to it. So start -> exit is one step from the best neighbour
    of j's cell, and exit -> goal is read off directly. Cells are bordered-map indices (the
    border is never stamped, so it reads as unreached).
    """
    to_ego = 1 if adjacent else -1
    from_ego = -1
    around = -1
    for e in range(num_exits):
        to_exit = -1
        for k in range(4):
            n = start + (-width, width, -1, 1)[k]
            if exit_stamp[e, n] == exit_mark[e]:
                d = exit_dist[e, n] + 1
                if to_exit < 0 or d < to_exit:
                    to_exit = d
        exit_to_goal = exit_dist[e, goal] if exit_stamp[e, goal] == exit_mark[e] else -1
        if to_exit >= 0 and (to_ego < 0 or to_exit + 1 < to_ego):
            to_ego = to_exit + 1
        if exit_to_goal >= 0 and (from_ego < 0 or exit_to_goal + 1 < from_ego):
            from_ego = exit_to_goal + 1
        if to_exit >= 0 and exit_to_goal >= 0:
            if around < 0 or to_exit + exit_to_goal < around:
                around = to_exit + exit_to_goal
    through = to_ego + from_ego if to_ego >= 0 and from_ego >= 0 else -1
    return through, around


@numba.njit(cache=True, boundscheck=False)
def _blocking_kernel(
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
    out: np.ndarray,
) -> None:
    num_envs, num_agents = positions.shape[0], positions.shape[1]
    # Bordered maps: a blocked one-cell ring around the map replaces every bounds check.
    cells = (obstacles.shape[1] + 2) * (obstacles.shape[2] + 2)
    blocked = np.empty(cells, dtype=np.bool_)
    dist = np.empty(cells, dtype=np.int32)
    stamp = np.zeros(cells, dtype=np.int64)
    queue = np.empty(cells, dtype=np.int64)
    visible = np.empty(num_agents, dtype=np.int64)
    exits = np.empty(4, dtype=np.int64)
    exit_dist = np.empty((4, cells), dtype=np.int32)
    exit_stamp = np.zeros((4, cells), dtype=np.int64)
    exit_mark = np.zeros(4, dtype=np.int64)
    mark = 0
    half = fov // 2
    # A path through the ego's cell that is replaced by a local detour of `limit` steps between
    # two of the cell's neighbours grows by at most limit - 2 < threshold steps.
    limit = threshold + 1
    for b in range(num_envs):
        height = heights[b]
        width = widths[b] + 2  # bordered: map cell (r, c) is (r + 1) * width + c + 1
        blocked[: (height + 2) * width] = True
        for r in range(height):
            for c in range(widths[b]):
                blocked[(r + 1) * width + c + 1] = obstacles[b, r, c]
        for i in range(num_agents):
            if not ego_mask[b, i]:
                continue
            row = positions[b, i, 0]
            col = positions[b, i, 1]
            ego = (row + 1) * width + col + 1
            # Static obstacles plus every other agent inside the ego's window (the agents are
            # taken off again after this ego).
            count = 0
            for r in range(max(row - half, 0), min(row - half + fov, height)):
                for c in range(max(col - half, 0), min(col - half + fov, width - 2)):
                    j = occupancy[b, r + margin, c + margin]
                    if j >= 0 and j != i:
                        blocked[(r + 1) * width + c + 1] = True
                        visible[count] = j
                        count += 1
            # Exits: the ego cell's free neighbours with all visible agents as obstacles.
            num_exits = 0
            for k in range(4):
                cell = ego + (-width, width, -1, 1)[k]
                if not blocked[cell]:
                    exits[num_exits] = cell
                    num_exits += 1
            # Shortcut for every j that is not next to the ego and whose goal is not the ego's
            # cell: its path through the cell enters and leaves through two exits, so if every
            # pair of exits is joined within `limit` steps around the cell (fewer obstacles for
            # j only shorten that), the ego costs j less than `threshold`; with < 2 exits no
            # shortest path crosses the cell at all.
            far_cleared = True
            if num_exits >= 2:
                blocked[ego] = True
                for e in range(num_exits - 1):
                    mark += 1
                    reach = _local_reach(
                        blocked, width, exits[e], exits, e + 1, num_exits, limit,
                        dist, stamp, mark, queue,
                    )
                    if reach < 0:
                        far_cleared = False
                        break
                blocked[ego] = False
            maps_ready = False
            for n in range(count):
                j = visible[n]
                start = (positions[b, j, 0] + 1) * width + positions[b, j, 1] + 1
                goal = (goals[b, j, 0] + 1) * width + goals[b, j, 1] + 1
                if goal == start:
                    continue  # already there: no path to lengthen
                adjacent = abs(positions[b, j, 0] - row) + abs(positions[b, j, 1] - col) == 1
                if goal == ego:
                    # With the ego on j's goal, j is cut off iff it could reach it before.
                    blocked[start] = False
                    mark += 1
                    reach = _bfs_from_goal(
                        blocked, width, goal, start, -1, dist, stamp, mark, queue
                    )
                    blocked[start] = True
                    if reach > 0:
                        out[b, i] = 1.0
                        break
                    continue
                if not adjacent and far_cleared:
                    continue
                if adjacent:
                    # A shortest path through the cell starts with the step onto it, then
                    # leaves through an exit: cleared if j reaches every exit around it.
                    blocked[start] = False
                    blocked[ego] = True
                    mark += 1
                    reach = _local_reach(
                        blocked, width, start, exits, 0, num_exits, limit,
                        dist, stamp, mark, queue,
                    )
                    blocked[ego] = False
                    blocked[start] = True
                    if reach >= 0:
                        continue
                if not maps_ready:
                    blocked[ego] = True
                    for e in range(num_exits):
                        mark += 1
                        exit_mark[e] = mark
                        _bfs_from_goal(
                            blocked, width, exits[e], -1, -1,
                            exit_dist[e], exit_stamp[e], mark, queue,
                        )
                    blocked[ego] = False
                    maps_ready = True
                through, around = _through_and_around(
                    width, start, goal, adjacent, num_exits,
                    exit_dist, exit_stamp, exit_mark,
                )
                if through < 0 or (0 <= around < through + threshold):
                    continue  # the cell is off j's ways, or a way around it is short enough
                # Exact length avoiding the cell, searched only as far as it can matter.
                blocked[start] = False
                blocked[ego] = True
                mark += 1
                after = _bfs_from_goal(
                    blocked, width, goal, start, through + threshold,
                    dist, stamp, mark, queue,
                )
                blocked[ego] = False
                blocked[start] = True
                if after < 0 or after - through >= threshold:
                    out[b, i] = 1.0
                    break
            for n in range(count):
                j = visible[n]
                blocked[(positions[b, j, 0] + 1) * width + positions[b, j, 1] + 1] = False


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
) -> np.ndarray:
    """Blocking label of every agent, ``float32[B, A]`` (1 blocking, 0 not or not evaluated).

    ``obstacles bool[B, H, W]`` with env b's map in ``[:heights[b], :widths[b]]``; ``occupancy``
    the padded agent-index map of `observe.pad_world` with its ``margin``; ``positions`` /
    ``goals int64[B, A, 2]``; ``ego_mask bool[B, A]`` selects the agents to label (all of them
    for the paper's rule, those on their goal for PRIMAL's).
    """
    out = np.zeros(positions.shape[:2], dtype=np.float32)
    _blocking_kernel(
        np.ascontiguousarray(obstacles, dtype=np.bool_),
        np.ascontiguousarray(heights, dtype=np.int64),
        np.ascontiguousarray(widths, dtype=np.int64),
        np.ascontiguousarray(positions, dtype=np.int64),
        np.ascontiguousarray(goals, dtype=np.int64),
        np.ascontiguousarray(occupancy), int(margin), int(fov), int(threshold),
        np.ascontiguousarray(ego_mask, dtype=np.bool_), out,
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
            for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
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
            start, goal = tuple(int(v) for v in positions[j]), tuple(int(v) for v in goals[j])
            before = _reference_distance(world, goal, start)
            world[row, col] = True
            after = _reference_distance(world, goal, start)
            if before >= 0 and (after < 0 or after - before >= threshold):
                labels[i] = 1.0
                break
    return labels
