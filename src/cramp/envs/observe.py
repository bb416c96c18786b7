"""Per-agent observations, action-validity masks and the neighbour graph (Paper III-A, III-F).

One compiled pass over every (env, agent) reads the agent's ``fov`` x ``fov`` window once and
writes all three, because the window scan is the dominant cost of a step.

Observation (PRIMAL's ``_observe``), ``uint8[4, fov, fov]`` with the agent at window cell
``(fov // 2, fov // 2)``, i.e. rows ``r - fov//2 .. r - fov//2 + fov - 1`` (``r-5 .. r+4`` for 10):

- channel 0: agents, the agent itself included;
- channel 1: the agent's own goal, only when it lies inside the window;
- channel 2: goals of the *visible* agents (other agents inside the window), clamped to the
  window border when they lie outside it;
- channel 3: obstacles; cells off the map (or in the padding of a smaller map) are obstacles.

With `heuristic_table` given (``EnvConfig.heuristic_channels``; DHC's heuristic maps) the
observation is ``uint8[8, fov, fov]``: channels 0-3 as above, then channel ``4 + k`` for move k
in (up, down, left, right) = 1 at the window cells (on the map, not an obstacle) from which
move k shortens the BFS distance to the agent's own goal, 0 elsewhere (off the map, obstacles,
the goal itself, cells that cannot reach the goal).

Goal vector: ``float32 [dr/mag, dc/mag, mag / scale]`` with ``dr = goal_row - row``,
``dc = goal_col - col``, ``mag`` the Euclidean length, ``scale`` 1 (PRIMAL's) or per env
(``height + width`` of the map with the heuristic channels); all zeros on the goal.

Validity (PRIMAL's ``_listNextValidActions``): stay is always valid; a move is valid iff its target
is on the map, not an obstacle, not occupied by any agent now, and the move is not the reverse of
the agent's previous chosen action (no previous action right after a reset).

Neighbour graph (Paper III-F): the other agents inside the window, nearest first (Euclidean
distance, ties by lower agent index), at most ``max_neighbors``; ``index`` (-1 padding),
``offset`` = neighbour position - ego position, ``weight`` = 1 / Euclidean distance, ``mask``.
"""

from __future__ import annotations

import functools

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from cramp.contracts import ACTION_DELTAS
from cramp.distances import _bfs_into
from cramp.envs.config import HEURISTIC_CHANNELS, OBSERVATION_CHANNELS
from cramp.envs.indexing import unsigned as _u

__all__ = [
    "CHANNEL_AGENTS",
    "CHANNEL_GOAL",
    "CHANNEL_HEURISTIC",
    "CHANNEL_NEIGHBOR_GOALS",
    "CHANNEL_OBSTACLES",
    "NUM_CHANNELS",
    "NUM_HEURISTIC_CHANNELS",
    "REVERSE_ACTION",
    "heuristic_table",
    "observe_agents",
    "crowd_window_fits",
    "pad_world",
    "ring_order",
    "wall_windows",
]

CHANNEL_AGENTS = 0
CHANNEL_GOAL = 1
CHANNEL_NEIGHBOR_GOALS = 2
CHANNEL_OBSTACLES = 3
NUM_CHANNELS = OBSERVATION_CHANNELS
CHANNEL_HEURISTIC = NUM_CHANNELS
"""First cost-to-go channel: channel ``CHANNEL_HEURISTIC + k`` is move k of (up, down, left,
right), i.e. channel ``3 + action`` for actions 1..4."""
NUM_HEURISTIC_CHANNELS = HEURISTIC_CHANNELS

REVERSE_ACTION = np.array([-1, 2, 1, 4, 3], dtype=np.int64)
"""``REVERSE_ACTION[a]`` undoes action a (up<->down, left<->right); stay has no reverse."""

# Row / column change of actions 0..4 (stay, up, down, left, right).
_DROW = ACTION_DELTAS[:, 0].copy()
_DCOL = ACTION_DELTAS[:, 1].copy()


@numba.njit(cache=True)
def _pad_kernel(
    obstacles: np.ndarray,
    heights: np.ndarray,
    widths: np.ndarray,
    positions: np.ndarray,
    margin: int,
    walls: np.ndarray,
    occupancy: np.ndarray,
) -> None:
    for b in range(positions.shape[0]):
        for r in range(heights[b]):
            for c in range(widths[b]):
                walls[b, r + margin, c + margin] = 1 if obstacles[b, r, c] else 0
        for i in range(positions.shape[1]):
            occupancy[b, positions[b, i, 0] + margin, positions[b, i, 1] + margin] = i


def pad_world(
    obstacles: np.ndarray,
    heights: np.ndarray,
    widths: np.ndarray,
    positions: np.ndarray,
    margin: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The padded maps every kernel here reads: ``walls uint8[B, H+2m, W+2m]`` (1 = obstacle,
    off the map or padding) and ``occupancy int32[B, H+2m, W+2m]`` (agent index or -1).

    Map cell ``(r, c)`` of env b is padded cell ``(r + m, c + m)``; with ``m >= fov`` and
    ``m >= crowd window`` no window ever needs a bounds check, which is what makes the scans fast.
    """
    num_envs, height, width = obstacles.shape
    shape = (num_envs, height + 2 * margin, width + 2 * margin)
    walls = np.ones(shape, dtype=np.uint8)
    occupancy = np.full(shape, -1, dtype=np.int32)
    _pad_kernel(
        np.ascontiguousarray(obstacles, dtype=np.bool_),
        np.ascontiguousarray(heights, dtype=np.int64),
        np.ascontiguousarray(widths, dtype=np.int64),
        np.ascontiguousarray(positions, dtype=np.int64),
        int(margin), walls, occupancy,
    )
    return walls, occupancy


@numba.njit(cache=True, boundscheck=False)
def _wall_windows_kernel(
    walls: np.ndarray, margin: int, fov: int, env_mask: np.ndarray, out: np.ndarray
) -> None:
    height = walls.shape[1] - 2 * margin
    width = walls.shape[2] - 2 * margin
    half = fov // 2
    for b in range(walls.shape[0]):
        if not env_mask[b]:
            continue
        for r in range(height):
            for c in range(width):
                cell = r * width + c
                for wr in range(fov):
                    for wc in range(fov):
                        out[b, cell, wr * fov + wc] = walls[
                            b, r - half + wr + margin, c - half + wc + margin
                        ]


def wall_windows(
    walls: np.ndarray,
    margin: int,
    fov: int,
    env_mask: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Obstacle channel of every map cell, ``uint8[B, H*W, fov*fov]`` (cell ``r*W + c``).

    The walls are fixed for an episode, so this table is built at reset (for the envs in
    ``env_mask``, into ``out`` when given) and each step copies 100 contiguous bytes per agent
    instead of gathering ten rows of the padded map (copied as 4-byte words, so only used for
    an even ``fov``; `observe_agents` ignores it otherwise). Same result either way; the
    `GridWorld` no longer passes it: at 64 x 64 agents on 20x20 the table is 2.6 MB, its reads
    miss the caches, and the gather from the padded map made the plain step loop about 1.2x
    faster (docs/performance.md, "Unlabelled step, plain loop").
    """
    num_envs = walls.shape[0]
    height = walls.shape[1] - 2 * margin
    width = walls.shape[2] - 2 * margin
    if out is None:
        out = np.ones((num_envs, height * width, fov * fov), dtype=np.uint8)
    if env_mask is None:
        env_mask = np.ones(num_envs, dtype=np.bool_)
    _wall_windows_kernel(walls, int(margin), int(fov), env_mask, out)
    return out


@numba.njit(cache=True, boundscheck=False)
def _heuristic_kernel(
    obstacles: np.ndarray, goals: np.ndarray, env_mask: np.ndarray, out: np.ndarray
) -> None:
    num_envs, num_agents = goals.shape[0], goals.shape[1]
    height, width = obstacles.shape[1], obstacles.shape[2]
    distance = np.empty((height, width), dtype=np.int32)
    queue = np.empty(height * width, dtype=np.int64)
    for b in range(num_envs):
        if not env_mask[b]:
            continue
        grid = obstacles[b]
        for i in range(num_agents):
            distance[:, :] = -1
            # The distance to the goal of every cell is the BFS distance from the goal (moves
            # are reversible); obstacles and cells cut off from the goal stay -1.
            _bfs_into(grid, goals[b, i, 0], goals[b, i, 1], distance, queue)
            for r in range(height):
                for c in range(width):
                    d = distance[r, c]
                    bits = 0
                    if d > 0:  # free, reachable, not the goal: some move gets one step closer
                        closer = d - 1
                        if r > 0 and distance[r - 1, c] == closer:
                            bits |= 1
                        if r + 1 < height and distance[r + 1, c] == closer:
                            bits |= 2
                        if c > 0 and distance[r, c - 1] == closer:
                            bits |= 4
                        if c + 1 < width and distance[r, c + 1] == closer:
                            bits |= 8
                    out[b, i, r, c] = bits


def heuristic_table(
    obstacles: np.ndarray,
    goals: np.ndarray,
    env_mask: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Cost-to-go moves of every agent at every cell, ``uint8[B, A, H, W]``: bit k (0 up,
    1 down, 2 left, 3 right) is set where that move shortens the BFS distance to the agent's
    goal (the neighbour is on the map, free, and exactly one step closer).

    ``obstacles bool[B, H, W]`` is the padded map buffer (cells beyond a smaller map are
    obstacles), ``goals int64[B, A, 2]``. Goals are fixed for an episode, so this is built at
    reset, one BFS per agent, for the envs in ``env_mask`` (into ``out`` when given), all in one
    compiled call; `observe_agents` then reads each agent's window of it. Obstacles, cells that
    cannot reach the goal and the goal itself hold 0.
    """
    obstacles = np.ascontiguousarray(obstacles, dtype=np.bool_)
    goals = np.ascontiguousarray(goals, dtype=np.int64)
    num_envs, height, width = obstacles.shape
    if out is None:
        out = np.zeros((num_envs, goals.shape[1], height, width), dtype=np.uint8)
    if env_mask is None:
        env_mask = np.ones(num_envs, dtype=np.bool_)
    _heuristic_kernel(obstacles, goals, np.ascontiguousarray(env_mask, dtype=np.bool_), out)
    return out


def ring_order(fov: int) -> tuple[np.ndarray, np.ndarray]:
    """Window cells sorted by squared distance from the agent's cell (ties by cell index):
    ``(cell int64[fov*fov], d2 int64[fov*fov])`` with ``cell = wr * fov + wc``.

    Scanning the window in this order meets the agents nearest first, so the neighbour list
    comes out (almost) sorted and only agents at equal distance need reordering by index.
    """
    return _ring_order_cached(int(fov))


@functools.lru_cache(maxsize=8)
def _ring_order_cached(fov: int) -> tuple[np.ndarray, np.ndarray]:
    half = fov // 2
    window_row, window_col = np.divmod(np.arange(fov * fov, dtype=np.int64), fov)
    d2 = (window_row - half) ** 2 + (window_col - half) ** 2
    order = np.argsort(d2, kind="stable").astype(np.int64)
    cells, distances = order, d2[order].astype(np.int64)
    cells.setflags(write=False)
    distances.setflags(write=False)
    return cells, distances


@intrinsic
def _copy_word(typingctx, dst, dst_index, src, src_index):
    """Copy 8 bytes from ``src[src_index:]`` to ``dst[dst_index:]`` (1-d uint8 arrays) as one
    unaligned 64-bit load and store; the caller keeps both ranges inside their arrays."""
    for array in (dst, src):
        if not (isinstance(array, types.Array) and array.ndim == 1 and array.layout == "C"
                and array.dtype == types.uint8):
            raise numba.core.errors.TypingError(
                f"_copy_word copies bytes between 1-d C-contiguous uint8 arrays, got {array}")
    sig = types.void(dst, dst_index, src, src_index)

    def codegen(context, builder, signature, args):
        dst_value, dst_at, src_value, src_at = args
        dst_array = context.make_array(signature.args[0])(context, builder, dst_value)
        src_array = context.make_array(signature.args[2])(context, builder, src_value)
        word = ir.IntType(64).as_pointer()
        value = builder.load(builder.bitcast(builder.gep(src_array.data, [src_at]), word), align=1)
        builder.store(value, builder.bitcast(builder.gep(dst_array.data, [dst_at]), word), align=1)
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, boundscheck=False)
def _observe_kernel(
    walls: np.ndarray,
    occupancy: np.ndarray,
    margin: int,
    windows: np.ndarray,
    crowd_free: np.ndarray,
    crowd_window: int,
    positions: np.ndarray,
    goals: np.ndarray,
    prev_action: np.ndarray,
    fov: int,
    max_neighbors: int,
    drow: np.ndarray,
    dcol: np.ndarray,
    reverse: np.ndarray,
    ring_cell: np.ndarray,
    ring_d2: np.ndarray,
    heuristic: np.ndarray,
    goal_scale: np.ndarray,
    observation: np.ndarray,
    goal_vector: np.ndarray,
    action_mask: np.ndarray,
    neighbor_index: np.ndarray,
    neighbor_offset: np.ndarray,
    neighbor_weight: np.ndarray,
    neighbor_mask: np.ndarray,
    crowd_density: np.ndarray,
) -> None:
    """Writes every element of every output (they may come from ``np.empty``).

    All arrays are C-contiguous and read through flat views, so each access is one offset.
    ``heuristic`` is the `heuristic_table` (``observation`` then has the cost-to-go channels)
    or has no envs; ``goal_scale[b]`` divides env b's goal-vector magnitude.
    """
    num_envs, num_agents = positions.shape[0], positions.shape[1]
    padded_height, padded_width = walls.shape[1], walls.shape[2]
    crowd_half = crowd_window // 2
    map_width = padded_width - 2 * margin
    plane = fov * fov
    half = fov // 2
    n = max_neighbors
    channels = observation.shape[2]
    use_heuristic = heuristic.shape[0] > 0
    heuristic_height, heuristic_width = heuristic.shape[2], heuristic.shape[3]
    heuristic_flat = heuristic.reshape(-1)
    # An agent's record (4 or 8 planes) is channels * plane bytes, so it is cleared as
    # channels * plane / 4 4-byte words; the obstacle plane comes from the per-episode table as
    # words too when fov is even (every plane then starts on a word boundary), 4x fewer stores
    # than bytes.
    record_words = channels * plane // 4
    use_windows = windows.shape[1] > 0
    obs_words = observation.reshape(-1).view(np.uint32)
    window_words = windows.reshape(-1)
    plane_words = plane // 4
    cells_per_env = windows.shape[1]
    # 1 / Euclidean distance of every squared window offset, so neighbour weights are lookups.
    inverse_distance = np.zeros(2 * plane + 1, dtype=np.float32)
    for d2 in range(1, inverse_distance.shape[0]):
        inverse_distance[d2] = 1.0 / np.sqrt(d2)
    # Flat views: the scans below are plain pointer arithmetic on contiguous rows.
    wall_flat = walls.reshape(-1)
    occ_flat = occupancy.reshape(-1)
    obs_flat = observation.reshape(-1)
    position_flat = positions.reshape(-1)
    goal_flat = goals.reshape(-1)
    goal_vector_flat = goal_vector.reshape(-1)
    mask_flat = action_mask.reshape(-1)
    index_flat = neighbor_index.reshape(-1)
    offset_flat = neighbor_offset.reshape(-1)
    weight_flat = neighbor_weight.reshape(-1)
    neighbor_mask_flat = neighbor_mask.reshape(-1)
    # Per window cell in ring order: its offset in the padded map from the agent's cell, and
    # whether it lies in the crowd window.
    ring_offset = np.empty(plane, dtype=np.int64)
    ring_in_crowd = np.empty(plane, dtype=np.int64)
    for p in range(plane):
        window_row = ring_cell[p] // fov
        window_col = ring_cell[p] - window_row * fov
        ring_offset[p] = (window_row - half) * padded_width + window_col - half
        ring_in_crowd[p] = (abs(window_row - half) <= crowd_half) & (
            abs(window_col - half) <= crowd_half
        )
    # Ring positions of the agents found in the window (self included), and the
    # neighbours' sort keys (d2 << 32) | j, kept sorted: by distance, then the lower index.
    found_at = np.empty(plane, dtype=np.int64)
    keys = np.empty(plane, dtype=np.int64)
    for b in range(num_envs):
        env_base = b * padded_height * padded_width
        for i in range(num_agents):
            agent = b * num_agents + i
            row = position_flat[_u(2 * agent)]
            col = position_flat[_u(2 * agent + 1)]
            top = row - half  # map coordinates of the window's top-left cell
            left = col - half
            obs_base = agent * channels * plane
            first_word = obs_base // 4
            for k in range(record_words):
                obs_words[_u(first_word + k)] = 0
            walls_out = obs_base + CHANNEL_OBSTACLES * plane
            if use_windows:
                source = ((b * cells_per_env) + row * map_width + col) * plane_words
                walls_word = walls_out // 4
                for k in range(plane_words):
                    obs_words[_u(walls_word + k)] = window_words[_u(source + k)]
            elif fov >= 8:
                # Rows as 8-byte words, the last one overlapping the one before it.
                for wr in range(fov):
                    src = env_base + (top + wr + margin) * padded_width + left + margin
                    dst = walls_out + wr * fov
                    for wc in range(0, fov - 8, 8):
                        # (mypy reads an intrinsic's signature with its typing context first.)
                        _copy_word(obs_flat, _u(dst + wc), wall_flat, _u(src + wc))  # type: ignore[call-arg]
                    _copy_word(obs_flat, _u(dst + fov - 8), wall_flat, _u(src + fov - 8))  # type: ignore[call-arg]
            else:
                for wr in range(fov):
                    src = env_base + (top + wr + margin) * padded_width + left + margin
                    for wc in range(fov):
                        obs_flat[_u(walls_out + wr * fov + wc)] = wall_flat[_u(src + wc)]
            here = env_base + (row + margin) * padded_width + col + margin
            # Branch-free compaction of the occupied window cells (the write always happens,
            # the count only grows for a hit): hits are unpredictable. One store per cell, the
            # ring position only: the scan is bound by stores, and reading the agent index
            # again for the hits (about 15 of 100 cells) is cheaper than storing it for all.
            count = 0
            for p in range(plane):
                found_at[_u(count)] = p
                count += occ_flat[_u(here + ring_offset[p])] >= 0
            # The agent itself comes first: its cell is the window's only one at distance 0.
            obs_flat[_u(obs_base + CHANNEL_AGENTS * plane + ring_cell[0])] = 1
            crowd = ring_in_crowd[0]
            num_keys = 0
            for k in range(1, count):
                ring = _u(found_at[_u(k)])
                j = occ_flat[_u(here + ring_offset[ring])]
                crowd += ring_in_crowd[ring]
                obs_flat[_u(obs_base + CHANNEL_AGENTS * plane + ring_cell[ring])] = 1
                goal_at = 2 * (b * num_agents + j)
                goal_wr = min(max(goal_flat[_u(goal_at)] - top, 0), fov - 1)
                goal_wc = min(max(goal_flat[_u(goal_at + 1)] - left, 0), fov - 1)
                goal_cell = goal_wr * fov + goal_wc
                obs_flat[_u(obs_base + CHANNEL_NEIGHBOR_GOALS * plane + goal_cell)] = 1
                # Insertion: keys arrive by distance already, so only ties move (rarely far).
                key = (ring_d2[ring] << 32) | j
                slot = num_keys
                while slot > 0 and keys[_u(slot - 1)] > key:
                    keys[_u(slot)] = keys[_u(slot - 1)]
                    slot -= 1
                keys[_u(slot)] = key
                num_keys += 1
            kept = min(num_keys, n)
            if crowd_window > 0:
                crowd_density[b, i] = crowd / crowd_free[b, row * map_width + col]
            slots = agent * n
            for s in range(kept):
                key = keys[_u(s)]
                j = key & 0xFFFFFFFF
                other = 2 * (b * num_agents + j)
                index_flat[_u(slots + s)] = j
                offset_flat[_u(2 * (slots + s))] = position_flat[_u(other)] - row
                offset_flat[_u(2 * (slots + s) + 1)] = position_flat[_u(other + 1)] - col
                neighbor_mask_flat[_u(slots + s)] = True
                weight_flat[_u(slots + s)] = inverse_distance[_u(key >> 32)]
            for s in range(kept, n):
                index_flat[_u(slots + s)] = -1
                offset_flat[_u(2 * (slots + s))] = 0
                offset_flat[_u(2 * (slots + s) + 1)] = 0
                neighbor_mask_flat[_u(slots + s)] = False
                weight_flat[_u(slots + s)] = 0.0

            goal_row = goal_flat[_u(2 * agent)]
            goal_col = goal_flat[_u(2 * agent + 1)]
            goal_wr = goal_row - top
            goal_wc = goal_col - left
            if 0 <= goal_wr < fov and 0 <= goal_wc < fov:
                obs_flat[_u(obs_base + CHANNEL_GOAL * plane + goal_wr * fov + goal_wc)] = 1
            d_row = goal_row - row
            d_col = goal_col - col
            vector = 3 * agent
            if d_row != 0 or d_col != 0:
                magnitude = np.sqrt(d_row * d_row + d_col * d_col)
                goal_vector_flat[_u(vector)] = d_row / magnitude
                goal_vector_flat[_u(vector + 1)] = d_col / magnitude
                goal_vector_flat[_u(vector + 2)] = magnitude / goal_scale[b]
            else:
                goal_vector_flat[_u(vector)] = 0.0
                goal_vector_flat[_u(vector + 1)] = 0.0
                goal_vector_flat[_u(vector + 2)] = 0.0

            masks = 5 * agent
            mask_flat[_u(masks)] = True
            forbidden = reverse[prev_action[b, i]] if prev_action[b, i] > 0 else -1
            for a in range(1, 5):
                target = _u(here + drow[a] * padded_width + dcol[a])
                # Branch-free: all three conditions are evaluated and combined.
                mask_flat[_u(masks + a)] = (
                    (a != forbidden) & (wall_flat[target] == 0) & (occ_flat[target] < 0)
                )

            if use_heuristic:
                # The window part that lies on the table (the rest stays 0 from the clear);
                # one byte of move bits per cell, spread over the four cost-to-go planes.
                row_from = max(top, 0)
                row_to = min(top + fov, heuristic_height)
                col_from = max(left, 0)
                col_to = min(left + fov, heuristic_width)
                table = agent * heuristic_height * heuristic_width
                out0 = obs_base + CHANNEL_HEURISTIC * plane
                for map_row in range(row_from, row_to):
                    src = table + map_row * heuristic_width
                    dst = out0 + (map_row - top) * fov - left
                    for map_col in range(col_from, col_to):
                        bits = heuristic_flat[_u(src + map_col)]
                        at = dst + map_col
                        obs_flat[_u(at)] = bits & 1
                        obs_flat[_u(at + plane)] = (bits >> 1) & 1
                        obs_flat[_u(at + 2 * plane)] = (bits >> 2) & 1
                        obs_flat[_u(at + 3 * plane)] = bits >> 3


def observe_agents(
    walls: np.ndarray,
    occupancy: np.ndarray,
    margin: int,
    positions: np.ndarray,
    goals: np.ndarray,
    prev_action: np.ndarray,
    fov: int,
    max_neighbors: int,
    windows: np.ndarray | None = None,
    crowd_free: np.ndarray | None = None,
    crowd_window: int = 0,
    heuristic: np.ndarray | None = None,
    goal_scale: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Observations, goal vectors, validity masks and neighbour graph of every agent.

    Inputs (B envs, A agents): ``walls`` / ``occupancy`` from `pad_world` with ``margin >= fov``
    for the same ``positions`` (distinct cells; the kernel relies on ``occupancy`` holding ``i``
    at agent i's cell: it takes the first agent its scan finds to be the agent itself),
    ``positions`` / ``goals int64[B, A, 2]`` in map coordinates, ``prev_action int64[B, A]``
    (0 after a reset), optionally the `wall_windows` table of the same walls (same result), and
    optionally ``crowd_free`` (`crowd.window_free_cells` for ``crowd_window``, which must fit in
    the observation window) to also return ``crowd_density float64[B, A]`` (the agents it
    counts are the ones this scan finds anyway). ``heuristic`` (the `heuristic_table` of the
    same maps and goals) adds the four cost-to-go channels; ``goal_scale float64[B]`` divides
    the goal-vector magnitude of each env (default 1: unchanged). Returns freshly allocated
    arrays: ``observation uint8[B, A, C, fov, fov]`` (C = 4, or 8 with ``heuristic``),
    ``goal_vector float32[B, A, 3]``,
    ``action_mask bool[B, A, 5]``, ``neighbor_index int64[B, A, N]``,
    ``neighbor_offset int64[B, A, N, 2]``, ``neighbor_weight float32[B, A, N]``,
    ``neighbor_mask bool[B, A, N]``.
    """
    if margin < fov:
        raise ValueError(f"margin ({margin}) must be at least fov ({fov})")
    num_envs, num_agents = positions.shape[:2]
    if windows is None or fov % 2:
        words = np.zeros((num_envs, 0, 0), dtype=np.uint32)
    else:
        words = np.ascontiguousarray(windows).view(np.uint32)
    if crowd_free is None:
        crowd_window = 0
        crowd_free = np.ones((num_envs, 1), dtype=np.int32)
    elif not crowd_window_fits(crowd_window, fov):
        raise ValueError(f"crowd window {crowd_window} does not fit in the {fov}x{fov} view")
    density = np.empty((num_envs, num_agents) if crowd_window else (0, 0), dtype=np.float64)
    channels = NUM_CHANNELS
    if heuristic is None:
        heuristic = np.zeros((0, 0, 0, 0), dtype=np.uint8)
    else:
        heuristic = np.ascontiguousarray(heuristic, dtype=np.uint8)
        want = (num_envs, num_agents, walls.shape[1] - 2 * margin, walls.shape[2] - 2 * margin)
        if heuristic.shape != want:
            raise ValueError(
                f"heuristic table must have shape [B, A, H, W] = {list(want)} (the map buffer "
                f"of walls), got {list(heuristic.shape)}"
            )
        channels += NUM_HEURISTIC_CHANNELS
    if goal_scale is None:
        goal_scale = np.ones(num_envs, dtype=np.float64)
    else:
        goal_scale = np.ascontiguousarray(goal_scale, dtype=np.float64).reshape(num_envs)
    n = int(max_neighbors)
    ring_cell, ring_d2 = ring_order(fov)
    # Uninitialised on purpose: the kernel writes every element (saves a zero-fill pass).
    out: dict[str, np.ndarray] = {
        "observation": np.empty((num_envs, num_agents, channels, fov, fov), dtype=np.uint8),
        "goal_vector": np.empty((num_envs, num_agents, 3), dtype=np.float32),
        "action_mask": np.empty((num_envs, num_agents, 5), dtype=np.bool_),
        "neighbor_index": np.empty((num_envs, num_agents, n), dtype=np.int64),
        "neighbor_offset": np.empty((num_envs, num_agents, n, 2), dtype=np.int64),
        "neighbor_weight": np.empty((num_envs, num_agents, n), dtype=np.float32),
        "neighbor_mask": np.empty((num_envs, num_agents, n), dtype=np.bool_),
    }
    _observe_kernel(
        np.ascontiguousarray(walls, dtype=np.uint8), np.ascontiguousarray(occupancy), int(margin),
        words, np.ascontiguousarray(crowd_free), int(crowd_window),
        np.ascontiguousarray(positions, dtype=np.int64),
        np.ascontiguousarray(goals, dtype=np.int64),
        np.ascontiguousarray(prev_action, dtype=np.int64), int(fov), n,
        _DROW, _DCOL, REVERSE_ACTION, ring_cell, ring_d2, heuristic, goal_scale,
        out["observation"], out["goal_vector"], out["action_mask"], out["neighbor_index"],
        out["neighbor_offset"], out["neighbor_weight"], out["neighbor_mask"], density,
    )
    if crowd_window:
        out["crowd_density"] = density
    return out


def crowd_window_fits(crowd_window: int, fov: int) -> bool:
    """Whether the odd ``crowd_window`` square around an agent lies inside its view
    (rows ``r - fov//2 .. r - fov//2 + fov - 1``)."""
    half = crowd_window // 2
    return half <= fov // 2 and half <= fov - fov // 2 - 1
