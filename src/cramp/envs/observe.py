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

Goal vector: ``float32 [dr/mag, dc/mag, mag]`` with ``dr = goal_row - row``,
``dc = goal_col - col``, ``mag`` the Euclidean length; all zeros on the goal.

Validity (PRIMAL's ``_listNextValidActions``): stay is always valid; a move is valid iff its target
is on the map, not an obstacle, not occupied by any agent now, and the move is not the reverse of
the agent's previous chosen action (no previous action right after a reset).

Neighbour graph (Paper III-F): the other agents inside the window, nearest first (Euclidean
distance, ties by lower agent index), at most ``max_neighbors``; ``index`` (-1 padding),
``offset`` = neighbour position - ego position, ``weight`` = 1 / Euclidean distance, ``mask``.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "CHANNEL_AGENTS",
    "CHANNEL_GOAL",
    "CHANNEL_NEIGHBOR_GOALS",
    "CHANNEL_OBSTACLES",
    "NUM_CHANNELS",
    "REVERSE_ACTION",
    "observe_agents",
    "crowd_window_fits",
    "pad_world",
    "wall_windows",
]

CHANNEL_AGENTS = 0
CHANNEL_GOAL = 1
CHANNEL_NEIGHBOR_GOALS = 2
CHANNEL_OBSTACLES = 3
NUM_CHANNELS = 4

REVERSE_ACTION = np.array([-1, 2, 1, 4, 3], dtype=np.int64)
"""``REVERSE_ACTION[a]`` undoes action a (up<->down, left<->right); stay has no reverse."""

# Row / column change of actions 0..4 (stay, up, down, left, right); same table as the rules.
_DROW = np.array([0, -1, 1, 0, 0], dtype=np.int64)
_DCOL = np.array([0, 0, 0, -1, 1], dtype=np.int64)


@numba.njit(cache=True)
def _clamp(value: int, low: int, high: int) -> int:
    if value < low:
        return low
    if value > high:
        return high
    return value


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
    an even ``fov``; `observe_agents` ignores it otherwise).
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
    observation: np.ndarray,
    goal_vector: np.ndarray,
    action_mask: np.ndarray,
    neighbor_index: np.ndarray,
    neighbor_offset: np.ndarray,
    neighbor_weight: np.ndarray,
    neighbor_mask: np.ndarray,
    crowd_density: np.ndarray,
) -> None:
    num_envs, num_agents = positions.shape[0], positions.shape[1]
    padded_height, padded_width = walls.shape[1], walls.shape[2]
    crowd_half = crowd_window // 2
    map_height = padded_height - 2 * margin
    map_width = padded_width - 2 * margin
    # The obstacle channel comes from the per-episode table as 4-byte words (fov even: every
    # channel starts on a word boundary), 4x fewer stores than bytes.
    use_windows = windows.shape[1] > 0
    obs_words = observation.reshape(-1).view(np.uint32) if use_windows else np.empty(
        0, dtype=np.uint32
    )
    plane_words = fov * fov // 4
    # 1 / Euclidean distance of every squared window offset, so neighbour weights are lookups.
    inverse_distance = np.zeros(2 * fov * fov + 1, dtype=np.float32)
    for d2 in range(1, inverse_distance.shape[0]):
        inverse_distance[d2] = 1.0 / np.sqrt(d2)
    # Flat views: the scans below are plain pointer arithmetic on contiguous rows.
    wall_flat = walls.reshape(-1)
    occ_flat = occupancy.reshape(-1)
    obs_flat = observation.reshape(-1)
    plane = fov * fov
    half = fov // 2
    # Agents of the env sorted by row (counting sort): the agents that can be inside a window
    # are one contiguous run, rows top..top+fov-1, so nobody scans all A agents or all cells.
    row_start = np.zeros(map_height + 1, dtype=np.int64)
    by_row = np.empty(num_agents, dtype=np.int64)
    fill = np.empty(map_height, dtype=np.int64)
    # Sort keys of the kept neighbours, ascending.
    slot_key = np.empty(max_neighbors, dtype=np.int64)
    # Agents found in the window (self included), in row order, and the neighbours' sort keys.
    found = np.empty(num_agents, dtype=np.int64)
    keys = np.empty(num_agents, dtype=np.int64)
    for b in range(num_envs):
        env_base = b * padded_height * padded_width
        row_start[:] = 0
        for i in range(num_agents):
            row_start[positions[b, i, 0] + 1] += 1
        for r in range(map_height):
            row_start[r + 1] += row_start[r]
            fill[r] = row_start[r]
        for i in range(num_agents):
            r = positions[b, i, 0]
            by_row[fill[r]] = i
            fill[r] += 1
        for i in range(num_agents):
            row = positions[b, i, 0]
            col = positions[b, i, 1]
            top = row - half  # map coordinates of the window's top-left cell
            left = col - half
            obs_base = (b * num_agents + i) * NUM_CHANNELS * plane
            walls_out = obs_base + CHANNEL_OBSTACLES * plane
            if use_windows:
                cell = row * map_width + col
                first_word = walls_out // 4
                for k in range(plane_words):
                    obs_words[first_word + k] = windows[b, cell, k]
            else:
                for wr in range(fov):
                    src = env_base + (top + wr + margin) * padded_width + left + margin
                    for wc in range(fov):
                        obs_flat[walls_out + wr * fov + wc] = wall_flat[src + wc]
            # Branch-free compaction of the agents whose column is inside the window (the write
            # always happens, the count only grows for a hit): hits are unpredictable.
            first = row_start[max(top, 0)]
            last = row_start[min(top + fov, map_height)]
            count = 0
            for k in range(first, last):
                j = by_row[k]
                c = positions[b, j, 1]
                found[count] = j
                count += (c >= left) & (c < left + fov)
            num_keys = 0
            crowd = 0
            for k in range(count):
                j = found[k]
                d_row = positions[b, j, 0] - row
                d_col = positions[b, j, 1] - col
                crowd += (abs(d_row) <= crowd_half) & (abs(d_col) <= crowd_half)
                agent_cell = (d_row + half) * fov + d_col + half
                obs_flat[obs_base + CHANNEL_AGENTS * plane + agent_cell] = 1
                if j == i:
                    continue
                goal_wr = _clamp(goals[b, j, 0] - top, 0, fov - 1)
                goal_wc = _clamp(goals[b, j, 1] - left, 0, fov - 1)
                goal_cell = goal_wr * fov + goal_wc
                obs_flat[obs_base + CHANNEL_NEIGHBOR_GOALS * plane + goal_cell] = 1
                # Sort key (d2 << 32) | j orders by distance, then by the lower index.
                keys[num_keys] = ((d_row * d_row + d_col * d_col) << 32) | j
                num_keys += 1
            # Rank selection of the max_neighbors smallest keys: each key's rank is the number of
            # smaller keys (keys are distinct). Branch-free compares, measured a little faster
            # than an insertion sort, whose branches are unpredictable here.
            for k in range(num_keys):
                key = keys[k]
                rank = 0
                for other in range(num_keys):
                    rank += keys[other] < key
                if rank < max_neighbors:
                    slot_key[rank] = key
            kept = min(num_keys, max_neighbors)
            if crowd_window > 0:
                crowd_density[b, i] = crowd / crowd_free[b, row * map_width + col]
            for s in range(kept):
                j = slot_key[s] & 0xFFFFFFFF
                d_row = positions[b, j, 0] - row
                d_col = positions[b, j, 1] - col
                neighbor_index[b, i, s] = j
                neighbor_offset[b, i, s, 0] = d_row
                neighbor_offset[b, i, s, 1] = d_col
                neighbor_mask[b, i, s] = True
                neighbor_weight[b, i, s] = inverse_distance[d_row * d_row + d_col * d_col]

            goal_row = goals[b, i, 0]
            goal_col = goals[b, i, 1]
            goal_wr = goal_row - top
            goal_wc = goal_col - left
            if 0 <= goal_wr < fov and 0 <= goal_wc < fov:
                obs_flat[obs_base + CHANNEL_GOAL * plane + goal_wr * fov + goal_wc] = 1
            d_row = goal_row - row
            d_col = goal_col - col
            if d_row != 0 or d_col != 0:
                magnitude = np.sqrt(d_row * d_row + d_col * d_col)
                goal_vector[b, i, 0] = d_row / magnitude
                goal_vector[b, i, 1] = d_col / magnitude
                goal_vector[b, i, 2] = magnitude

            action_mask[b, i, 0] = True
            forbidden = reverse[prev_action[b, i]] if prev_action[b, i] > 0 else -1
            here = env_base + (row + margin) * padded_width + col + margin
            for a in range(1, 5):
                target = here + drow[a] * padded_width + dcol[a]
                # Branch-free: all three conditions are evaluated and combined.
                action_mask[b, i, a] = (
                    (a != forbidden) & (wall_flat[target] == 0) & (occ_flat[target] < 0)
                )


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
) -> dict[str, np.ndarray]:
    """Observations, goal vectors, validity masks and neighbour graph of every agent.

    Inputs (B envs, A agents): ``walls`` / ``occupancy`` from `pad_world` with ``margin >= fov``,
    ``positions`` / ``goals int64[B, A, 2]`` in map coordinates, ``prev_action int64[B, A]``
    (0 after a reset), optionally the `wall_windows` table of the same walls (faster), and
    optionally ``crowd_free`` (`crowd.window_free_cells` for ``crowd_window``, which must fit in
    the observation window) to also return ``crowd_density float64[B, A]`` (the agents it
    counts are the ones this scan finds anyway). Returns freshly allocated arrays:
    ``observation uint8[B, A, 4, fov, fov]``, ``goal_vector float32[B, A, 3]``,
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
    density = np.zeros((num_envs, num_agents) if crowd_window else (0, 0), dtype=np.float64)
    n = int(max_neighbors)
    out = {
        "observation": np.zeros((num_envs, num_agents, NUM_CHANNELS, fov, fov), dtype=np.uint8),
        "goal_vector": np.zeros((num_envs, num_agents, 3), dtype=np.float32),
        "action_mask": np.zeros((num_envs, num_agents, 5), dtype=np.bool_),
        "neighbor_index": np.full((num_envs, num_agents, n), -1, dtype=np.int64),
        "neighbor_offset": np.zeros((num_envs, num_agents, n, 2), dtype=np.int64),
        "neighbor_weight": np.zeros((num_envs, num_agents, n), dtype=np.float32),
        "neighbor_mask": np.zeros((num_envs, num_agents, n), dtype=np.bool_),
    }
    _observe_kernel(
        np.ascontiguousarray(walls), np.ascontiguousarray(occupancy), int(margin),
        words, np.ascontiguousarray(crowd_free), int(crowd_window),
        np.ascontiguousarray(positions, dtype=np.int64),
        np.ascontiguousarray(goals, dtype=np.int64),
        np.ascontiguousarray(prev_action, dtype=np.int64), int(fov), n,
        _DROW, _DCOL, REVERSE_ACTION,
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
