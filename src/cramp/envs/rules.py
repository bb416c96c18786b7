"""Collision systems of the grid world: who moves when agents' moves conflict (Paper III-A, III-B).

One call resolves one joint step for a batch of ``B`` envs with ``A`` agents each. Env ``b``'s
map is ``obstacles[b, :heights[b], :widths[b]]``; cells beyond it are padding and behave exactly
as off the map. Both systems reproduce POGEMA 1.4 (``on_target='nothing'``) step for step; the
parity check lives in ``tests/pogema_parity/``.

``PRIORITY`` (PRIMAL, PICO; POGEMA ``'priority'``)
    Agents act one at a time in index order. Agent ``i`` moves iff its target cell is inside the
    map, is not an obstacle, and is not occupied *at that moment* by any agent (one that already
    moved this step or one that has not acted yet). So a follower moves into a leader's cell only
    when the leader has the lower index, and rotations are blocked.

``SOFT`` (POGEMA ``'soft'``, the setting of the POGEMA benchmark)
    Simultaneous: (1) a move into an obstacle or off the map becomes a stay; (2) two agents that
    would swap cells both stay; (3) repeat until nothing changes: where several agents claim one
    cell, an agent staying in that cell keeps it, otherwise the claimant with the lowest index
    keeps it; every other claimant stays and so claims its own cell, which may push out an agent
    moving into that cell (a cascade). Trains of followers and rotations of 3+ agents move.

Outcomes and counting (PICO's counters; the paper's collision count is their sum)
    ``OUTCOME_STAY`` for action 0, ``OUTCOME_MOVED`` for a move that happened, otherwise the
    reason the move failed, checked in the order bounds, obstacle, agent. Under ``SOFT`` an agent
    reverted by a swap, by losing a claim, or by a cascade (its target cell ended up kept by an
    agent that was itself reverted, directly or through any chain of such reverts) counts exactly
    one agent collision, its own; the agents that caused the cascade count theirs separately. An
    agent whose move runs into an obstacle or off the map counts that kind only, never an agent
    collision as well. Every non-stay action counts as a move, failed or not.

Why the soft cascade is one pass: the lowest-index claimant of a cell can only lose that cell to
an agent staying in it, and then every claimant of the cell loses; so non-lowest claimants always
lose, and after that each revert can push out at most the one claimant left on the reverted
agent's own cell. A stack of stayers therefore reaches the fixed point in O(A) per env.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numba
import numpy as np

from cramp.contracts import ACTION_DELTAS, COLLISION_SYSTEMS, PRIORITY, SOFT
from cramp.envs.indexing import unsigned as _u

__all__ = [
    "ACTION_DELTAS",
    "COLLISION_SYSTEMS",
    "OUTCOME_COLLISION_AGENT",
    "OUTCOME_COLLISION_BOUNDS",
    "OUTCOME_COLLISION_OBSTACLE",
    "OUTCOME_MOVED",
    "OUTCOME_STAY",
    "PRIORITY",
    "SOFT",
    "collision_system_code",
    "resolve_moves",
]

# ACTION_DELTAS: ``[5, 2]`` int64 (d_row, d_col) per action: stay, up, down, left, right.
# COLLISION_SYSTEMS: names accepted by :func:`collision_system_code` (the ``collision_system=``
# strings of make_env) and their codes PRIORITY / SOFT. All defined in `cramp.contracts`.

OUTCOME_STAY = 0
OUTCOME_MOVED = 1
OUTCOME_COLLISION_AGENT = 2
OUTCOME_COLLISION_OBSTACLE = 3
OUTCOME_COLLISION_BOUNDS = 4

# Error kinds the kernel reports back instead of raising, so that Python can name env, agent and
# cell in the message (numba exceptions cannot format them cheaply).
_ERR_NONE = 0
_ERR_ACTION = 1
ERR_OFF_MAP = 2
ERR_ON_OBSTACLE = 3
ERR_SHARED_CELL = 4
"""Error codes of an invalid joint position, shared by every kernel that checks positions
(this module, the PIBT shield): ``raise_position_error`` turns one into its message."""

_DELTA_ROW = ACTION_DELTAS[:, 0].copy()
_DELTA_COL = ACTION_DELTAS[:, 1].copy()


def collision_system_code(name: str | int) -> int:
    """Map ``"priority"``/``"soft"`` (or an already valid code) to ``PRIORITY``/``SOFT``."""
    if isinstance(name, (int, np.integer)) and not isinstance(name, bool):
        if int(name) in (PRIORITY, SOFT):
            return int(name)
        raise ValueError(f"collision system code must be {PRIORITY} or {SOFT}, got {name}")
    systems: Mapping[Any, int] = COLLISION_SYSTEMS  # any key: a bool or unhashable one fails
    try:
        return systems[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"collision_system must be one of {sorted(COLLISION_SYSTEMS)}, got {name!r}"
        ) from None


@numba.njit(cache=True, boundscheck=False)
def _resolve_kernel(
    positions, actions, obstacles, heights, widths, system, delta_row, delta_col,
    new_positions, outcome, error,
):
    # Flat views and unsigned indices throughout: with 3-d indexing and a helper call per agent
    # this kernel took 6x longer (docs/performance.md, "The collision kernel and the observation
    # scan").
    num_envs, num_agents = actions.shape
    grid_width = obstacles.shape[2]
    grid_cells = obstacles.shape[1] * grid_width
    # Flat-cell scratch maps shared by all envs: every env clears the cells it touched before the
    # next one starts, so each map is allocated and filled once per call, not once per env.
    occupant = np.full(grid_cells, -1, np.int64)
    claimant = np.full(grid_cells, -1, np.int64)
    source = np.empty(num_agents, np.int64)
    target = np.empty(num_agents, np.int64)  # the cell of a static outcome MOVED, else source
    moving = np.zeros(num_agents, np.bool_)
    stack = np.empty(num_agents, np.int64)
    position_flat = positions.reshape(-1)
    action_flat = actions.reshape(-1)
    obstacle_flat = obstacles.reshape(-1)
    new_flat = new_positions.reshape(-1)
    outcome_flat = outcome.reshape(-1)

    for b in range(num_envs):
        height = heights[b]
        width = widths[b]
        env_cells = b * grid_cells
        first = b * num_agents
        # Check the joint position and find every agent's static outcome: a move off the map
        # or into an obstacle fails whatever the others do (checked in that order).
        for i in range(num_agents):
            row = position_flat[_u(2 * (first + i))]
            col = position_flat[_u(2 * (first + i) + 1)]
            action = action_flat[_u(first + i)]
            if action < 0 or action > 4:
                error[0], error[1], error[2] = _ERR_ACTION, b, i
                return
            if row < 0 or row >= height or col < 0 or col >= width:
                error[0], error[1], error[2] = ERR_OFF_MAP, b, i
                return
            cell = row * grid_width + col
            if obstacle_flat[_u(env_cells + cell)]:
                error[0], error[1], error[2] = ERR_ON_OBSTACLE, b, i
                return
            if occupant[_u(cell)] >= 0:
                error[0], error[1], error[2], error[3] = ERR_SHARED_CELL, b, i, occupant[_u(cell)]
                return
            occupant[_u(cell)] = i
            source[_u(i)] = cell
            result = OUTCOME_STAY
            goes_to = cell
            if action != 0:
                target_row = row + delta_row[action]
                target_col = col + delta_col[action]
                if target_row < 0 or target_row >= height or target_col < 0 or target_col >= width:
                    result = OUTCOME_COLLISION_BOUNDS
                elif obstacle_flat[_u(env_cells + target_row * grid_width + target_col)]:
                    result = OUTCOME_COLLISION_OBSTACLE
                else:
                    result = OUTCOME_MOVED
                    goes_to = target_row * grid_width + target_col
            target[_u(i)] = goes_to
            outcome_flat[_u(first + i)] = result
            moving[_u(i)] = result == OUTCOME_MOVED

        if system == PRIORITY:
            # One at a time in index order, into cells free at that moment.
            for i in range(num_agents):
                if moving[_u(i)]:
                    cell = target[_u(i)]
                    if occupant[_u(cell)] >= 0:
                        outcome_flat[_u(first + i)] = OUTCOME_COLLISION_AGENT
                        target[_u(i)] = source[_u(i)]
                    else:
                        occupant[_u(source[_u(i)])] = -1
                        occupant[_u(cell)] = i
            for i in range(num_agents):
                cell = target[_u(i)]  # where agent i ended up
                row = cell // grid_width
                new_flat[_u(2 * (first + i))] = row
                new_flat[_u(2 * (first + i) + 1)] = cell - row * grid_width
                occupant[_u(cell)] = -1
            continue

        # SOFT, rule (1) is the static outcome above. Rule (2): swaps. An agent's target has one
        # occupant, so each pair is met once, from its lower index; the partner is still moving
        # then because it belongs to no other pair.
        for i in range(num_agents):
            if moving[_u(i)]:
                j = occupant[_u(target[_u(i)])]
                if j > i and moving[_u(j)] and target[_u(j)] == source[_u(i)]:
                    moving[_u(i)] = False
                    moving[_u(j)] = False
                    outcome_flat[_u(first + i)] = OUTCOME_COLLISION_AGENT
                    outcome_flat[_u(first + j)] = OUTCOME_COLLISION_AGENT
        # Rule (3): increasing index order makes the first claimant of a cell its lowest.
        for i in range(num_agents):
            if moving[_u(i)] and claimant[_u(target[_u(i)])] < 0:
                claimant[_u(target[_u(i)])] = i
        stack_size = 0
        for i in range(num_agents):
            if moving[_u(i)] and claimant[_u(target[_u(i)])] != i:
                moving[_u(i)] = False
                outcome_flat[_u(first + i)] = OUTCOME_COLLISION_AGENT
            if not moving[_u(i)]:
                stack[_u(stack_size)] = i
                stack_size += 1
        # Every stayer keeps its own cell, pushing out the one claimant still moving into it.
        while stack_size > 0:
            stack_size -= 1
            loser = claimant[_u(source[_u(stack[_u(stack_size)])])]
            if loser >= 0 and moving[_u(loser)]:
                moving[_u(loser)] = False
                outcome_flat[_u(first + loser)] = OUTCOME_COLLISION_AGENT
                stack[_u(stack_size)] = loser
                stack_size += 1
        for i in range(num_agents):
            cell = target[_u(i)] if moving[_u(i)] else source[_u(i)]
            row = cell // grid_width
            new_flat[_u(2 * (first + i))] = row
            new_flat[_u(2 * (first + i) + 1)] = cell - row * grid_width
            claimant[_u(target[_u(i)])] = -1
            occupant[_u(source[_u(i)])] = -1


def _raise_kernel_error(error: np.ndarray, positions: np.ndarray, actions: np.ndarray) -> None:
    kind, b, i, other = (int(v) for v in error)
    if kind == _ERR_ACTION:
        raise ValueError(
            f"actions[{b}, {i}] = {int(actions[b, i])}: env {b}, agent {i} has an action outside "
            "0..4 (0 stay, 1 up, 2 down, 3 left, 4 right)"
        )
    raise_position_error(kind, b, i, other, positions)


def raise_position_error(kind: int, b: int, i: int, other: int, positions: np.ndarray) -> None:
    """Raise the ``ValueError`` of position error ``kind`` (``ERR_*``) found at env ``b``,
    agent ``i`` (``other``: the agent sharing its cell); return for any other code."""
    cell = tuple(int(v) for v in positions[b, i])
    if kind == ERR_OFF_MAP:
        raise ValueError(f"positions[{b}, {i}]: env {b}, agent {i} is off the map at cell {cell}")
    if kind == ERR_ON_OBSTACLE:
        raise ValueError(f"positions[{b}, {i}]: env {b}, agent {i} is on an obstacle at {cell}")
    if kind == ERR_SHARED_CELL:
        raise ValueError(f"positions[{b}]: env {b}, agents {other} and {i} share cell {cell}")


def resolve_moves(
    positions: np.ndarray,
    actions: np.ndarray,
    obstacles: np.ndarray,
    heights: np.ndarray,
    widths: np.ndarray,
    system: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Resolve one joint step of ``B`` envs under a collision system (Paper III-A, III-B).

    Args:
        positions: int64 ``[B, A, 2]`` current (row, col) of every agent; distinct free cells
            inside each env's map.
        actions: int64 ``[B, A]`` in ``0..4`` (stay, up, down, left, right).
        obstacles: bool ``[B, H, W]``, True = obstacle; env ``b`` uses ``[:heights[b],
            :widths[b]]`` and everything beyond is off its map.
        heights, widths: int64 ``[B]`` map size of each env, at most ``H`` and ``W``.
        system: ``PRIORITY`` or ``SOFT``.

    Returns:
        ``(new_positions, outcome)``: int64 ``[B, A, 2]`` and int8 ``[B, A]`` of ``OUTCOME_*``.

    Raises:
        ValueError: a shape, an action, a position or the system is invalid; the message names
            the env, the agent and the cell.
    """
    system = collision_system_code(system)
    positions = np.ascontiguousarray(positions, dtype=np.int64)
    actions = np.ascontiguousarray(actions, dtype=np.int64)
    obstacles = np.ascontiguousarray(obstacles, dtype=np.bool_)
    heights = np.ascontiguousarray(heights, dtype=np.int64)
    widths = np.ascontiguousarray(widths, dtype=np.int64)
    if actions.ndim != 2:
        raise ValueError(f"actions must have shape [B, A], got {actions.shape}")
    num_envs, num_agents = actions.shape
    if positions.shape != (num_envs, num_agents, 2):
        raise ValueError(
            f"positions must have shape [B, A, 2] = {(num_envs, num_agents, 2)} to match "
            f"actions {actions.shape}, got {positions.shape}"
        )
    if obstacles.ndim != 3 or obstacles.shape[0] != num_envs:
        raise ValueError(f"obstacles must have shape [B={num_envs}, H, W], got {obstacles.shape}")
    for name, sizes, limit in (("heights", heights, obstacles.shape[1]),
                               ("widths", widths, obstacles.shape[2])):
        if sizes.shape != (num_envs,):
            raise ValueError(f"{name} must have shape [B] = ({num_envs},), got {sizes.shape}")
        bad = np.flatnonzero((sizes < 1) | (sizes > limit))
        if bad.size:
            b = int(bad[0])
            raise ValueError(
                f"{name}[{b}] = {int(sizes[b])}: env {b}'s map size must lie in 1..{limit} "
                f"(the obstacles array is {obstacles.shape[1]}x{obstacles.shape[2]})"
            )
    new_positions = np.empty_like(positions)
    outcome = np.empty((num_envs, num_agents), dtype=np.int8)
    error = np.zeros(4, dtype=np.int64)
    _resolve_kernel(
        positions, actions, obstacles, heights, widths, system, _DELTA_ROW, _DELTA_COL,
        new_positions, outcome, error,
    )
    if error[0] != _ERR_NONE:
        _raise_kernel_error(error, positions, actions)
    return new_positions, outcome
