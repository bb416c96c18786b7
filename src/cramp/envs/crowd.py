"""Crowd density, the crowding threshold zeta and the crowd-aware reward R_n (Paper III-E).

Decisions on the paper's open points (see docs/environment.md):

- density = agents in the ``window`` x ``window`` square centred on the agent, the agent itself
  counted, divided by the free on-map cells of that square, the agent's own cell counted; cells
  off the map (or in a smaller map's padding) are not cells at all, so they count in neither.
- ``zeta = min(zeta_max, zeta_base + A / (F - A))`` per env, with ``F = H*W*(1-d)`` the free cells
  of the instance (d its obstacle fraction); ``zeta_max`` when ``F - A <= 0``.
- Only an agent whose position changed this step can earn R_n. Its density *before* is measured
  at its old cell with the old positions of everyone, *after* at its new cell with the new
  positions. Entering (``before < zeta <= after``) pays ``-magnitude``, leaving
  (``before >= zeta > after``) pays ``+magnitude``, anything else 0.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["crowd_density", "crowd_reward", "crowd_zeta", "window_free_cells"]


@numba.njit(cache=True, boundscheck=False)
def _density_kernel(
    walls: np.ndarray,
    occupancy: np.ndarray,
    margin: int,
    positions: np.ndarray,
    window: int,
    out: np.ndarray,
) -> None:
    half = window // 2
    for b in range(positions.shape[0]):
        for i in range(positions.shape[1]):
            top = positions[b, i, 0] + margin - half
            left = positions[b, i, 1] + margin - half
            agents = 0
            free = 0
            for r in range(top, top + window):
                for c in range(left, left + window):
                    # Off-map and padding cells are walls, so they count in neither total.
                    if walls[b, r, c] == 0:
                        free += 1
                        if occupancy[b, r, c] >= 0:
                            agents += 1
            # free >= 1: the agent's own cell is a free on-map cell.
            out[b, i] = agents / free


def crowd_density(
    walls: np.ndarray,
    occupancy: np.ndarray,
    margin: int,
    positions: np.ndarray,
    window: int,
) -> np.ndarray:
    """Crowd density of every agent, ``float64[B, A]``.

    ``walls`` / ``occupancy`` are the padded maps of `observe.pad_world` (``margin >= window``),
    ``positions int64[B, A, 2]`` in map coordinates.
    """
    if margin < window:
        raise ValueError(f"margin ({margin}) must be at least the crowd window ({window})")
    out = np.empty(positions.shape[:2], dtype=np.float64)
    _density_kernel(
        np.ascontiguousarray(walls), np.ascontiguousarray(occupancy), int(margin),
        np.ascontiguousarray(positions, dtype=np.int64), int(window), out,
    )
    return out


@numba.njit(cache=True, boundscheck=False)
def _free_cells_kernel(
    walls: np.ndarray, margin: int, window: int, env_mask: np.ndarray, out: np.ndarray
) -> None:
    height = walls.shape[1] - 2 * margin
    width = walls.shape[2] - 2 * margin
    half = window // 2
    for b in range(walls.shape[0]):
        if not env_mask[b]:
            continue
        for r in range(height):
            for c in range(width):
                free = 0
                for wr in range(r - half + margin, r - half + margin + window):
                    for wc in range(c - half + margin, c - half + margin + window):
                        free += walls[b, wr, wc] == 0
                out[b, r * width + c] = free


def window_free_cells(
    walls: np.ndarray,
    margin: int,
    window: int,
    env_mask: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Free on-map cells of the ``window`` x ``window`` square around every map cell,
    ``int32[B, H*W]`` (cell ``r*W + c``): the density denominators, fixed for an episode, so
    `observe.observe_agents` only has to count agents (it has them in hand already)."""
    num_envs = walls.shape[0]
    height = walls.shape[1] - 2 * margin
    width = walls.shape[2] - 2 * margin
    if out is None:
        out = np.zeros((num_envs, height * width), dtype=np.int32)
    if env_mask is None:
        env_mask = np.ones(num_envs, dtype=np.bool_)
    _free_cells_kernel(walls, int(margin), int(window), env_mask, out)
    return out


def crowd_zeta(
    num_agents: int, free_cells: np.ndarray, zeta_base: float, zeta_max: float
) -> np.ndarray:
    """Per-env crowding threshold ``min(zeta_max, zeta_base + A / (F - A))``, ``float64[B]``.

    ``free_cells`` is ``F = H*W*(1-d)`` of each env's instance; where ``F - A <= 0`` the map is
    saturated and zeta is ``zeta_max``.
    """
    spare = np.asarray(free_cells, dtype=np.float64) - float(num_agents)
    zeta = np.full(spare.shape, float(zeta_max))
    roomy = spare > 0
    zeta[roomy] = np.minimum(zeta_max, zeta_base + num_agents / spare[roomy])
    return zeta


def crowd_reward(
    before: np.ndarray,
    after: np.ndarray,
    moved: np.ndarray,
    zeta: np.ndarray,
    magnitude: float,
) -> np.ndarray:
    """R_n of every agent, ``float64[B, A]``: ``-magnitude`` for entering a zeta-crowded window,
    ``+magnitude`` for leaving one, 0 otherwise and for agents that did not change cell.

    ``before`` / ``after``: densities ``[B, A]`` at the old cell with the old positions and at the
    new cell with the new positions; ``moved``: bool ``[B, A]``; ``zeta``: ``[B]``.
    """
    threshold = np.asarray(zeta, dtype=np.float64)[:, None]
    entering = moved & (before < threshold) & (after >= threshold)
    leaving = moved & (before >= threshold) & (after < threshold)
    return magnitude * (leaving.astype(np.float64) - entering.astype(np.float64))
