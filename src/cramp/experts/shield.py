"""CS-PIBT: a collision shield that turns per-agent action preferences into a collision-free step.

Veerapaneni, Wang, Li et al., "Improving Learnt Local MAPF Policies with Heuristic Search"
(ICAPS 2024) call it *CS-PIBT*: each agent ranks its five actions (a learnt policy's
probabilities sorted, or BFS distances for the no-learning baseline), and PIBT (Okumura et al.,
"Priority inheritance with backtracking for iterative multi-agent path finding", AIJ 2022)
plans the agents in priority order, each taking its most preferred cell that keeps the joint
step free of vertex and swap conflicts. An agent that wants a cell held by an agent without a
move yet lends it its priority and that agent is planned first (*inheritance*); when it cannot
move away, the requester tries its next preference (*backtracking*). The PIBT kernel itself is
`cramp.experts.pibt.pibt_step` with caller-given (``preset``) candidates, the same code LaCAM
uses as its configuration generator.

Priorities (PIBT's dynamic priorities): at `PIBTShield.reset` an agent starts at its BFS
distance to its goal divided by (number of free cells + 1), a value in [0, 1) that favours long
trips. Before each step an agent off its goal gains +1, an agent on its goal falls back to its
starting value. Agents are planned in decreasing priority, ties by lower index.

Executing the joint step under a collision system (`cramp.envs.rules`):

``soft``
    A PIBT step has no vertex and no swap conflict, so POGEMA's soft rule executes it unchanged
    (following and rotations included).
``priority``
    Agents act one at a time in index order, so a follower behind a leader with a *higher*
    index finds the leader's cell still held. A sequential pass in index order replays the step
    and turns every move into a cell held at that agent's turn into a stay (which may make later
    followers stay too). Replaying the result moves exactly the same agents, so nothing
    collides.

Either way, with ``check=True`` (the default) the actions are run once more through
`cramp.envs.rules.resolve_moves` and any failed move becomes a stay (a safety net; counted in
`PIBTShield.repairs`, which stays 0 unless the shield has a bug).

Everything for the whole batch happens in one compiled call per step; scratch space is
allocated in `PIBTShield.__init__` and `PIBTShield.reset`, none per step. The only per-env
Python is in `reset` (one batched BFS call per env whose goals changed).
"""

from __future__ import annotations

import numbers
from typing import Any

import numba
import numpy as np

from cramp.distances import UNREACHABLE, bfs_distance_maps
from cramp.envs.rules import (
    ACTION_DELTAS,
    ERR_OFF_MAP,
    ERR_ON_OBSTACLE,
    ERR_SHARED_CELL,
    OUTCOME_COLLISION_AGENT,
    PRIORITY,
    collision_system_code,
    raise_position_error,
    resolve_moves,
)
from cramp.experts.lacam_graph import neighbor_table
from cramp.experts.pibt import EMPTY, Graph, Scratch, make_scratch, pibt_step, seed_rng

__all__ = ["PIBTShield", "bfs_preferences", "preferences_from_scores"]

# Error kinds the kernel reports instead of raising (so Python can name env, agent and cell).
# Position errors use the rules' codes (and messages); these two are the shield's own.
_ERR_NONE = 0
_ERR_PREFERENCE = 10
_ERR_NO_CELL = 11

# The kernel's graphs without the swap technique: placeholders, since only PIBT's own ordering
# and the swap technique read them (PIBT's ordering is always off here).
_NO_GRAPHS = (
    np.full((1, 1, 4), EMPTY, dtype=np.int32),
    np.zeros((1, 1), dtype=np.int32),
    np.full((1, 1), EMPTY, dtype=np.int32),
    np.zeros((1, 1, 1), dtype=np.int32),
)


@numba.njit(cache=True)
def _check_env(b, positions, preferences, obstacles, heights, widths, occupied_now, error):
    """Validate env ``b``'s positions (on its map, free, distinct) and preference rows (each a
    permutation of 0..4). Leaves ``occupied_now`` clear. Returns False and fills ``error``."""
    num_agents = positions.shape[1]
    grid_width = obstacles.shape[2]
    height = heights[b]
    width = widths[b]
    ok = True
    filled = 0
    for i in range(num_agents):
        row = positions[b, i, 0]
        col = positions[b, i, 1]
        if row < 0 or row >= height or col < 0 or col >= width:
            error[0], error[1], error[2] = ERR_OFF_MAP, b, i
            ok = False
            break
        if obstacles[b, row, col]:
            error[0], error[1], error[2] = ERR_ON_OBSTACLE, b, i
            ok = False
            break
        cell = row * grid_width + col
        if occupied_now[cell] != EMPTY:
            error[0], error[1], error[2], error[3] = ERR_SHARED_CELL, b, i, occupied_now[cell]
            ok = False
            break
        occupied_now[cell] = i
        filled = i + 1
        seen = 0
        for k in range(5):
            action = preferences[b, i, k]
            if action < 0 or action > 4 or (seen >> action) & 1:
                seen = -1
                break
            seen |= 1 << action
        if seen != 31:
            error[0], error[1], error[2] = _ERR_PREFERENCE, b, i
            ok = False
            break
    for i in range(filled):
        occupied_now[positions[b, i, 0] * grid_width + positions[b, i, 1]] = EMPTY
    return ok


@numba.njit(cache=True)
def _before(priorities, b, first, second):
    """Is ``first`` planned before ``second``: higher priority, ties by lower index."""
    p = priorities[b, first]
    q = priorities[b, second]
    return p > q or (p == q and first < second)


@numba.njit(cache=True)
def _shield_kernel(
    positions,
    goals,
    preferences,
    active,
    obstacles,
    heights,
    widths,
    system,
    priorities,
    initial,
    orders,
    actions,
    current,
    next_cells,
    neighbors,
    degree,
    goal_cells,
    distance,
    swap,
    scratch,
    rng,
    error,
):
    """One CS-PIBT step for every active env: priorities, candidates, PIBT, execution pass.

    With ``swap``, env b's graph (``neighbors[b]``, ``degree[b]``, ``goal_cells[b]``,
    ``distance[b]``) feeds PIBT's swap technique; without it they are placeholders.
    All inputs are validated before any state changes, so an error leaves the shield as it was.
    """
    num_envs, num_agents = actions.shape
    grid_width = obstacles.shape[2]
    occupied_now = scratch.occupied_now
    occupied_next = scratch.occupied_next
    candidates = scratch.candidates
    for b in range(num_envs):
        if active[b] and not _check_env(
            b, positions, preferences, obstacles, heights, widths, occupied_now, error
        ):
            return
    for b in range(num_envs):
        if not active[b]:
            for i in range(num_agents):
                actions[b, i] = 0
            continue
        height = heights[b]
        width = widths[b]
        # Dynamic priorities: +1 off the goal, back to the starting value on it.
        for i in range(num_agents):
            if positions[b, i, 0] == goals[b, i, 0] and positions[b, i, 1] == goals[b, i, 1]:
                priorities[b, i] = initial[b, i]
            else:
                priorities[b, i] += 1.0
        # Planning order: insertion sort of last step's order (nearly sorted already).
        order = orders[b]
        for k in range(1, num_agents):
            agent = order[k]
            j = k - 1
            while j >= 0 and _before(priorities, b, agent, order[j]):
                order[j + 1] = order[j]
                j -= 1
            order[j + 1] = agent
        # Candidates: the preference order mapped to cells, moves off the map or into
        # obstacles dropped; stay keeps the place its preference gives it.
        for i in range(num_agents):
            row = positions[b, i, 0]
            col = positions[b, i, 1]
            here = row * grid_width + col
            current[i] = here
            occupied_now[here] = i
            next_cells[i] = EMPTY
            count = 0
            for k in range(5):
                action = preferences[b, i, k]
                # The rules' own table (numba freezes the global array as a constant).
                r = row + ACTION_DELTAS[action, 0]
                c = col + ACTION_DELTAS[action, 1]
                if r < 0 or r >= height or c < 0 or c >= width or obstacles[b, r, c]:
                    continue
                candidates[i, count] = r * grid_width + c
                count += 1
            scratch.candidate_count[i] = count
        # Caller-given candidates (preset): PIBT reads the graph only for the swap technique.
        e = b if swap else 0
        graph = Graph(neighbors[e], degree[e], goal_cells[e], distance[e])
        planned = pibt_step(order, current, next_cells, graph, scratch, rng, swap, True)
        # Every reservation PIBT leaves is some agent's next cell: this clears the table.
        for i in range(num_agents):
            if next_cells[i] != EMPTY:
                occupied_next[next_cells[i]] = EMPTY
        if not planned:
            # Unreachable with stay among the candidates and no constraints; kept as a guard.
            error[0], error[1] = _ERR_NO_CELL, b
            for i in range(num_agents):
                occupied_now[current[i]] = EMPTY
            return
        for i in range(num_agents):
            step = next_cells[i] - current[i]
            if step == 0:
                actions[b, i] = 0
            elif step == -grid_width:
                actions[b, i] = 1
            elif step == grid_width:
                actions[b, i] = 2
            elif step == -1:
                actions[b, i] = 3
            else:
                actions[b, i] = 4
        if system == PRIORITY:
            # Sequential pass in index order: a move into a cell held at the agent's turn (by an
            # agent with a higher index that has not left it yet, or that stays) becomes a stay.
            for i in range(num_agents):
                if actions[b, i] == 0:
                    continue
                target = next_cells[i]
                if occupied_now[target] != EMPTY:
                    actions[b, i] = 0
                    next_cells[i] = current[i]
                else:
                    occupied_now[current[i]] = EMPTY
                    occupied_now[target] = i
            for i in range(num_agents):
                occupied_now[next_cells[i]] = EMPTY
        else:
            for i in range(num_agents):
                occupied_now[current[i]] = EMPTY


def _check_mask(envs: Any, num_envs: int) -> np.ndarray:
    if envs is None:
        return np.ones(num_envs, dtype=np.bool_)
    mask = np.asarray(envs)
    if mask.dtype != np.bool_ or mask.shape != (num_envs,):
        raise ValueError(
            f"envs must be None or a bool array of shape [B] = ({num_envs},), "
            f"got {mask.dtype} of shape {mask.shape}"
        )
    return np.ascontiguousarray(mask)


def _check_points(value: Any, name: str, num_envs: int, num_agents: int | None) -> np.ndarray:
    points = np.asarray(value)
    if points.ndim != 3 or points.shape[0] != num_envs or points.shape[2] != 2:
        raise ValueError(f"{name} must have shape [B={num_envs}, A, 2], got {points.shape}")
    if num_agents is not None and points.shape[1] != num_agents:
        raise ValueError(
            f"{name} has {points.shape[1]} agents per env, the shield was reset with {num_agents}"
        )
    if points.size and not np.issubdtype(points.dtype, np.integer):
        raise ValueError(f"{name} must hold integers, got dtype {points.dtype}")
    return np.ascontiguousarray(points, dtype=np.int64)


class PIBTShield:
    """Batched CS-PIBT collision shield (Veerapaneni et al., ICAPS 2024; PIBT: Okumura et al.,
    AIJ 2022) for ``B`` envs with ``A`` agents each.

    Args:
        obstacles: bool ``[B, H, W]``, True = obstacle; env ``b``'s map is
            ``obstacles[b, :heights[b], :widths[b]]`` and the cells beyond it are off its map.
        heights, widths: int64 ``[B]``, each env's map size (1..H, 1..W).
        collision_system: ``"priority"`` or ``"soft"`` (`cramp.envs.rules`): the rule under
            which the env executes the returned actions.
        seed: seed of the PIBT kernel's generator. With caller-given candidates the kernel
            draws no random numbers (with or without swap), so the shield is deterministic:
            ties between preferences are the caller's business (`bfs_preferences`).
        check: re-run the actions through `cramp.envs.rules.resolve_moves` and turn any failed
            move into a stay (a safety net; `repairs` counts such moves and stays 0).
        swap: turn on PIBT's swap technique (Okumura, "Improving LaCAM for Scalable Eventually
            Optimal Multi-Agent Pathfinding", IJCAI 2023; the same code LaCAM's configuration
            generator runs). Two agents meeting head-on in a corridor, where plain PIBT pushes
            one back and forth, back out together to a cell where they can pass. The agent that
            backs away does so against its preference order (reversed), so the executed action
            is no longer the policy's top choice there. Off by default (CS-PIBT as published).
            Costs the goal distances as int32 ``[B, A, H * W]`` once more.

    Use: `reset` at the start of an episode (it computes the agents' goal distance maps, kept
    in `distances`, and the starting priorities), then `step` once per env step. Memory:
    ``distances`` is int32 ``[B, A, H, W]``.
    """

    def __init__(
        self,
        obstacles: np.ndarray,
        heights: np.ndarray,
        widths: np.ndarray,
        collision_system: str = "priority",
        seed: int = 0,
        *,
        check: bool = True,
        swap: bool = False,
    ) -> None:
        grid = np.asarray(obstacles)
        if grid.ndim != 3 or grid.dtype != np.bool_:
            raise ValueError(
                f"obstacles must be a bool array [B, H, W], got {grid.dtype} of shape {grid.shape}"
            )
        num_envs, height, width = grid.shape
        sizes = []
        for name, value, limit in (("heights", heights, height), ("widths", widths, width)):
            array = np.asarray(value)
            if array.shape != (num_envs,) or not np.issubdtype(array.dtype, np.integer):
                raise ValueError(
                    f"{name} must be an integer array of shape [B] = ({num_envs},), "
                    f"got {array.dtype} of shape {array.shape}"
                )
            bad = np.flatnonzero((array < 1) | (array > limit))
            if bad.size:
                b = int(bad[0])
                raise ValueError(
                    f"{name}[{b}] = {int(array[b])}: env {b}'s map size must lie in 1..{limit}"
                )
            sizes.append(np.ascontiguousarray(array, dtype=np.int64))
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
            raise ValueError(f"seed must be an integer, got {seed!r}")
        self._system: int = collision_system_code(collision_system)
        self.collision_system = "priority" if self._system == PRIORITY else "soft"
        self._obstacles: np.ndarray = np.ascontiguousarray(grid)
        self._heights: np.ndarray = sizes[0]
        self._widths: np.ndarray = sizes[1]
        self._check: bool = bool(check)
        if not isinstance(swap, (bool, np.bool_)):
            raise ValueError(f"swap must be True or False, got {swap!r}")
        self.swap: bool = bool(swap)
        """PIBT's swap technique is on (`PIBTShield` docstring)."""
        self.repairs: int = 0
        """Moves the ``check`` pass had to turn into stays since construction (0 unless bug)."""
        rows = np.arange(height)[None, :, None] < self._heights[:, None, None]
        cols = np.arange(width)[None, None, :] < self._widths[:, None, None]
        self._free_cells: np.ndarray = np.count_nonzero(rows & cols & ~grid, axis=(1, 2))
        self._rng: np.ndarray = seed_rng(int(seed))
        self._error: np.ndarray = np.zeros(4, dtype=np.int64)
        self._ready: np.ndarray = np.zeros(num_envs, dtype=np.bool_)
        self._num_agents: int | None = None
        self._graphs: tuple[np.ndarray, ...] = _NO_GRAPHS
        if self.swap:
            # Per env, once: the free 4-neighbours of every buffer cell (flat row * W + col, the
            # env's own map only; the padding beyond it is an obstacle).
            neighbors = np.full((num_envs, height * width, 4), EMPTY, dtype=np.int32)
            degree = np.zeros((num_envs, height * width), dtype=np.int32)
            for b in range(num_envs):
                own = np.ones((height, width), dtype=np.bool_)
                h, w = int(self._heights[b]), int(self._widths[b])
                own[:h, :w] = grid[b, :h, :w]
                neighbors[b], degree[b] = neighbor_table(own)
            self._graphs = (neighbors, degree, *_NO_GRAPHS[2:])
        self._allocate(0)

    @property
    def num_envs(self) -> int:
        return int(self._obstacles.shape[0])

    @property
    def num_agents(self) -> int | None:
        """Agents per env since the last `reset` (None before it)."""
        return self._num_agents

    @property
    def distances(self) -> np.ndarray:
        """int32 ``[B, A, H, W]``: BFS distance of every cell to agent ``a``'s goal in env ``b``
        (``UNREACHABLE`` = -1 on obstacles, off the env's map and in other components), as of the
        last `reset` of that env. Read-only view."""
        view = self._distance_maps.view()
        view.flags.writeable = False
        return view

    @property
    def goals(self) -> np.ndarray:
        """int64 ``[B, A, 2]``: the goals `distances` belong to. Read-only view."""
        view = self._goals.view()
        view.flags.writeable = False
        return view

    @property
    def priorities(self) -> np.ndarray:
        """float64 ``[B, A]``: the priorities the last `step` planned with (a copy)."""
        return self._priorities.copy()

    def _allocate(self, num_agents: int) -> None:
        num_envs, height, width = self._obstacles.shape
        self._num_agents = num_agents if num_agents else None
        self._distance_maps: np.ndarray = np.full(
            (num_envs, num_agents, height, width), UNREACHABLE, np.int32
        )
        self._goals: np.ndarray = np.full((num_envs, num_agents, 2), -1, dtype=np.int64)
        self._maps_ready: np.ndarray = np.zeros(num_envs, dtype=np.bool_)
        self._priorities: np.ndarray = np.zeros((num_envs, num_agents), dtype=np.float64)
        self._initial: np.ndarray = np.zeros((num_envs, num_agents), dtype=np.float64)
        self._orders: np.ndarray = np.tile(np.arange(num_agents, dtype=np.int32), (num_envs, 1))
        self._actions: np.ndarray = np.zeros((num_envs, num_agents), dtype=np.int64)
        self._current: np.ndarray = np.empty(num_agents, dtype=np.int32)
        self._next_cells: np.ndarray = np.empty(num_agents, dtype=np.int32)
        self._scratch: Scratch = make_scratch(num_agents, height * width)
        self._ready[:] = False
        if self.swap:
            # The agents' goal cells and goal distances (unreachable: V, more than any
            # distance) beside the maps' neighbour tables, as `pibt_step`'s `Graph` wants them.
            cells = height * width
            self._graphs = (
                *self._graphs[:2], np.full((num_envs, num_agents), EMPTY, dtype=np.int32),
                np.full((num_envs, num_agents, cells), cells, dtype=np.int32),
            )

    def reset(
        self, positions: np.ndarray, goals: np.ndarray, envs: np.ndarray | None = None
    ) -> None:
        """(Re)start the priorities of the envs in ``envs`` (bool ``[B]``, None = all);
        ``positions`` and ``goals`` are int64 ``[B, A, 2]`` (row, col).

        Computes the goal distance maps of those envs (`cramp.distances.bfs_distance_maps`,
        skipped for an env whose goals did not change) and sets each agent's priority to its
        start's distance to its goal over (free cells + 1). A different agent count than before
        needs a reset of all envs. Raises ``ValueError`` for bad shapes, a position or goal off
        the env's map or on an obstacle, two agents on one cell, or a goal that cannot be
        reached from its agent's position.
        """
        mask = _check_mask(envs, self.num_envs)
        positions = _check_points(positions, "positions", self.num_envs, None)
        goals = _check_points(goals, "goals", self.num_envs, positions.shape[1])
        num_agents = positions.shape[1]
        if num_agents != (self._num_agents or 0):
            if not mask.all():
                raise ValueError(
                    f"positions have {num_agents} agents per env, the shield {self._num_agents}: "
                    "changing the agent count needs a reset of every env (envs=None)"
                )
            self._allocate(num_agents)
        agents = np.arange(num_agents)
        for b in np.flatnonzero(mask).tolist():
            height, width = int(self._heights[b]), int(self._widths[b])
            grid = self._obstacles[b, :height, :width]
            for name, points in (("positions", positions[b]), ("goals", goals[b])):
                off = np.flatnonzero(
                    (points[:, 0] < 0)
                    | (points[:, 0] >= height)
                    | (points[:, 1] < 0)
                    | (points[:, 1] >= width)
                )
                if off.size:
                    i = int(off[0])
                    raise ValueError(
                        f"{name}[{b}, {i}] = {tuple(points[i].tolist())}: env {b}, agent {i} is "
                        f"off its {height}x{width} map"
                    )
                blocked = np.flatnonzero(grid[points[:, 0], points[:, 1]])
                if blocked.size:
                    i = int(blocked[0])
                    raise ValueError(
                        f"{name}[{b}, {i}] = {tuple(points[i].tolist())}: env {b}, agent {i} is "
                        "on an obstacle"
                    )
            flat = positions[b, :, 0] * width + positions[b, :, 1]
            if np.unique(flat).size != num_agents:
                raise ValueError(f"positions[{b}]: two agents of env {b} share a cell")
            if not (self._maps_ready[b] and np.array_equal(self._goals[b], goals[b])):
                maps = bfs_distance_maps(grid, goals[b])
                self._distance_maps[b] = UNREACHABLE
                self._distance_maps[b, :, :height, :width] = maps
                self._goals[b] = goals[b]
                self._maps_ready[b] = True
                if self.swap:
                    full = self._distance_maps[b].reshape(num_agents, -1)
                    self._graphs[3][b] = np.where(full < 0, full.shape[1], full)
                    self._graphs[2][b] = goals[b, :, 0] * self._obstacles.shape[2] + goals[b, :, 1]
            start = self._distance_maps[b, agents, positions[b, :, 0], positions[b, :, 1]]
            cut_off = np.flatnonzero(start == UNREACHABLE)
            if cut_off.size:
                i = int(cut_off[0])
                raise ValueError(
                    f"goals[{b}, {i}] = {tuple(goals[b, i].tolist())}: env {b}, agent {i} cannot "
                    f"reach its goal from {tuple(positions[b, i].tolist())}"
                )
            self._initial[b] = start / (float(self._free_cells[b]) + 1.0)
            self._priorities[b] = self._initial[b]
            self._orders[b] = agents
            self._ready[b] = True

    def step(
        self,
        positions: np.ndarray,
        goals: np.ndarray,
        preferences: np.ndarray,
        envs: np.ndarray | None = None,
    ) -> np.ndarray:
        """One shielded joint step: int64 ``[B, A]`` actions that the env executes with zero
        collisions under the shield's collision system.

        ``preferences`` is int64 ``[B, A, 5]``, each row a permutation of the actions 0..4, most
        preferred first (`bfs_preferences`, or `preferences_from_scores` of a policy's logits).
        Envs not in ``envs`` (bool ``[B]``, None = all) get stay (0) and keep their priorities.

        Each env in ``envs`` must have been `reset`; ``goals`` decide who stands on its goal
        (priority reset). Raises ``ValueError`` naming env and agent for bad shapes, positions
        off the map, on obstacles or shared, and preference rows that are not permutations; the
        shield's state is then unchanged. The returned array is new on every call.
        """
        mask = _check_mask(envs, self.num_envs)
        not_ready = np.flatnonzero(mask & ~self._ready)
        if not_ready.size:
            raise ValueError(f"env {int(not_ready[0])} was not reset before step")
        num_agents = self._num_agents or 0
        positions = _check_points(positions, "positions", self.num_envs, num_agents)
        goals = _check_points(goals, "goals", self.num_envs, num_agents)
        prefs = np.asarray(preferences)
        if prefs.shape != (self.num_envs, num_agents, 5):
            raise ValueError(
                f"preferences must have shape [B, A, 5] = {(self.num_envs, num_agents, 5)}, "
                f"got {prefs.shape}"
            )
        if prefs.size and not np.issubdtype(prefs.dtype, np.integer):
            raise ValueError(f"preferences must hold integer actions, got dtype {prefs.dtype}")
        prefs = np.ascontiguousarray(prefs, dtype=np.int64)
        self._error[:] = _ERR_NONE
        neighbors, degree, goal_cells, distance = self._graphs if self.swap else _NO_GRAPHS
        _shield_kernel(
            positions,
            goals,
            prefs,
            mask,
            self._obstacles,
            self._heights,
            self._widths,
            self._system,
            self._priorities,
            self._initial,
            self._orders,
            self._actions,
            self._current,
            self._next_cells,
            neighbors,
            degree,
            goal_cells,
            distance,
            self.swap,
            self._scratch,
            self._rng,
            self._error,
        )
        if self._error[0] != _ERR_NONE:
            self._raise(positions, prefs)
        actions = self._actions.copy()
        if self._check and num_agents:
            self._repair(positions, actions, mask)
        return actions

    def _repair(self, positions: np.ndarray, actions: np.ndarray, mask: np.ndarray) -> None:
        """The safety net: failed moves under the env's own rule become stays. Replaying the
        result moves the same agents under either rule, so one pass suffices."""
        whole = bool(mask.all())
        index = slice(None) if whole else mask
        _, outcome = resolve_moves(
            positions[index],
            actions[index],
            self._obstacles[index],
            self._heights[index],
            self._widths[index],
            self._system,
        )
        failed = outcome >= OUTCOME_COLLISION_AGENT
        if failed.any():
            self.repairs += int(np.count_nonzero(failed))
            if whole:
                actions[failed] = 0
            else:
                sub = actions[mask]
                sub[failed] = 0
                actions[mask] = sub

    def _raise(self, positions: np.ndarray, preferences: np.ndarray) -> None:
        kind, b, i, other = (int(v) for v in self._error)
        raise_position_error(kind, b, i, other, positions)
        if kind == _ERR_PREFERENCE:
            raise ValueError(
                f"preferences[{b}, {i}] = {preferences[b, i].tolist()}: env {b}, agent {i}'s "
                "preferences must be a permutation of the actions 0..4"
            )
        raise RuntimeError(f"PIBT found no cell for an agent of env {b} (a shield bug)")


def _generator(rng: Any) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        return np.random.default_rng()
    if isinstance(rng, numbers.Integral) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"rng must be a numpy Generator, an integer seed or None, got {rng!r}")


def bfs_preferences(
    positions: np.ndarray,
    goals: np.ndarray,
    distances: np.ndarray | PIBTShield,
    rng: np.random.Generator | int | None = 0,
) -> np.ndarray:
    """Greedy BFS preferences, int64 ``[B, A, 5]``: every agent's five actions ordered by the
    BFS distance to its goal of the cell each leads to, moves off the map or into obstacles last.

    ``distances`` is int32 ``[B, A, H, W]`` goal distance maps with ``UNREACHABLE`` (< 0) on
    obstacles and off-map cells, or a `PIBTShield`, whose `PIBTShield.distances` are used (its
    last reset must have been for these ``goals``, else ``ValueError``). Ties (and the order of
    the blocked moves) are broken uniformly at random by ``rng``: a ``numpy.random.Generator``
    (advanced; pass the same one every step) or an integer seed. Since a neighbour's distance
    differs from the agent's own by exactly one on a grid, stay is never tied with a move.
    """
    if isinstance(distances, PIBTShield):
        maps = distances._distance_maps
        expected = distances._goals
        points = np.asarray(goals)
        if points.shape != expected.shape or not np.array_equal(points, expected):
            raise ValueError(
                "goals differ from the goals of the shield's last reset (its distance maps "
                "belong to those): reset the shield with these goals"
            )
    else:
        maps = np.asarray(distances)
        if maps.ndim != 4 or not np.issubdtype(maps.dtype, np.integer):
            raise ValueError(
                f"distances must be integer maps [B, A, H, W] or a PIBTShield, got "
                f"{maps.dtype} of shape {maps.shape}"
            )
    generator = _generator(rng)
    num_envs, num_agents, height, width = maps.shape
    points = np.asarray(positions)
    if points.shape != (num_envs, num_agents, 2) or (
        points.size and not np.issubdtype(points.dtype, np.integer)
    ):
        raise ValueError(
            f"positions must be integers of shape [B, A, 2] = {(num_envs, num_agents, 2)}, "
            f"got {points.dtype} of shape {points.shape}"
        )
    targets = points.astype(np.int64)[:, :, None, :] + ACTION_DELTAS[None, None]
    rows = targets[..., 0]
    cols = targets[..., 1]
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    d = maps[
        np.arange(num_envs)[:, None, None],
        np.arange(num_agents)[None, :, None],
        np.clip(rows, 0, height - 1),
        np.clip(cols, 0, width - 1),
    ]
    blocked = ~inside | (d < 0)
    keys = np.where(blocked, float(height * width + 1), d.astype(np.float64))
    keys += generator.random(keys.shape)
    return np.argsort(keys, axis=-1).astype(np.int64)


def preferences_from_scores(scores: np.ndarray) -> np.ndarray:
    """Preferences from per-action scores (a policy's logits or probabilities), int64
    ``[..., 5]``: actions by decreasing score, equal scores in increasing action index. NaN
    scores come last."""
    values = np.asarray(scores)
    if values.ndim < 1 or values.shape[-1] != 5:
        raise ValueError(f"scores must have shape [..., 5] (one per action), got {values.shape}")
    if not np.issubdtype(values.dtype, np.number) or np.iscomplexobj(values):
        raise ValueError(f"scores must be real numbers, got dtype {values.dtype}")
    return np.argsort(-values.astype(np.float64), axis=-1, kind="stable").astype(np.int64)

