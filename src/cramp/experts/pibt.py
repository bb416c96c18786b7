"""PIBT, Priority Inheritance with Backtracking (Okumura et al., AIJ 2022), as a numba kernel.

PIBT computes one joint step: agents are visited in priority order and each takes the free
neighbouring cell (or its own cell) closest to its goal. An agent that wants a cell occupied by an
agent without a move yet lends it its priority (*inheritance*): the occupant must move first, and
when it cannot, the requester tries its next-best cell (*backtracking*). LaCAM (Okumura, AAAI
2023) uses this one-step planner as its configuration generator, with some agents' next cells
fixed in advance by the search's constraints (`cramp.experts.lacam`). The CS-PIBT collision
shield (`cramp.experts.shield`) calls the same kernel with the candidate order of every agent
given by the caller (``preset``: a policy's or BFS action preferences) instead of goal distances.

Cells are flat indices ``row * width + col``; all arrays here are preallocated by the caller so
one step allocates nothing. The recursion of the paper is an explicit stack because numba's
recursion support is fragile under ``cache=True``.

Conflict model (the ``soft`` rule): two agents may not take the same cell (vertex conflict) nor
exchange cells (swap conflict); an agent may enter the cell its neighbour leaves in the same step
(following), including cycles of three or more agents (rotations).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["EMPTY", "pibt_step", "random_unit", "seed_rng"]

EMPTY = -1
"""Marker for "no agent" in the occupancy tables and "no cell yet" in ``next_cells``."""

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def seed_rng(seed: int) -> np.ndarray:
    """Return the one-word xorshift64* state for ``seed`` (never zero, as xorshift requires)."""
    # splitmix64 finaliser spreads small consecutive seeds over the whole state space.
    z = (int(seed) * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    z ^= z >> 31
    return np.array([z or 1], dtype=np.uint64)


@numba.njit(cache=True)
def random_next(state: np.ndarray) -> np.uint64:
    """Advance the xorshift64* generator held in ``state[0]`` and return 64 random bits."""
    x = state[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    state[0] = x
    return x * np.uint64(0x2545F4914F6CDD1D)


@numba.njit(cache=True)
def random_unit(state: np.ndarray) -> float:
    """A uniform float in [0, 1) from the top 53 bits of the generator."""
    return float(random_next(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True)
def _fill_candidates(
    agent: int,
    current: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    distance: np.ndarray,
    candidates: np.ndarray,
    candidate_count: np.ndarray,
    candidate_next: np.ndarray,
    keys: np.ndarray,
    rng: np.ndarray,
) -> None:
    """Write ``agent``'s next-cell candidates, best first: neighbours and its own cell, sorted by
    goal distance with a random tie-break (PIBT's greedy choice)."""
    here = current[agent]
    count = degree[here] + 1
    for k in range(count - 1):
        cell = neighbors[here, k]
        candidates[agent, k] = cell
        keys[k] = distance[agent, cell] + random_unit(rng)
    candidates[agent, count - 1] = here
    keys[count - 1] = distance[agent, here] + random_unit(rng)
    # Insertion sort: at most five entries.
    for k in range(1, count):
        cell = candidates[agent, k]
        key = keys[k]
        j = k - 1
        while j >= 0 and keys[j] > key:
            keys[j + 1] = keys[j]
            candidates[agent, j + 1] = candidates[agent, j]
            j -= 1
        keys[j + 1] = key
        candidates[agent, j + 1] = cell
    candidate_count[agent] = count
    candidate_next[agent] = 0


@numba.njit(cache=True)
def _exits(
    cell: int,
    came_from: int,
    neighbors: np.ndarray,
    degree: np.ndarray,
    occupied_now: np.ndarray,
    goals: np.ndarray,
) -> tuple[int, int]:
    """Neighbours of ``cell`` other than ``came_from`` that an agent could step into to let
    another pass, and one of them. A dead-end cell held by an agent resting on its goal does
    not count: that agent would have to leave its goal."""
    count = 0
    last = EMPTY
    for k in range(degree[cell]):
        other = neighbors[cell, k]
        if other == came_from:
            continue
        occupant = occupied_now[other]
        if degree[other] == 1 and occupant != EMPTY and goals[occupant] == other:
            continue
        count += 1
        last = other
    return count, last


@numba.njit(cache=True)
def _swap_required(
    pusher: int,
    puller: int,
    pusher_cell: int,
    puller_cell: int,
    neighbors: np.ndarray,
    degree: np.ndarray,
    occupied_now: np.ndarray,
    goals: np.ndarray,
    distance: np.ndarray,
) -> bool:
    """Would pushing ``puller`` ahead of ``pusher`` down a corridor fail to let them pass?

    Simulates the push while it brings ``pusher`` closer to its goal: reaching a cell with two
    exits means ``puller`` can step aside (no swap needed). Otherwise, a swap is needed when at
    the end ``puller`` still wants to go back past ``pusher`` and ``pusher`` still wants to go on
    (or rests on its goal). Strictly decreasing distance bounds the walk.
    """
    behind = pusher_cell
    ahead = puller_cell
    while distance[pusher, ahead] < distance[pusher, behind]:
        count, onward = _exits(ahead, behind, neighbors, degree, occupied_now, goals)
        if count >= 2:
            return False
        if count == 0:
            break
        behind = ahead
        ahead = onward
    return distance[puller, behind] < distance[puller, ahead] and (
        distance[pusher, behind] == 0 or distance[pusher, ahead] < distance[pusher, behind]
    )


@numba.njit(cache=True)
def _swap_possible(
    follower_cell: int,
    leader_cell: int,
    neighbors: np.ndarray,
    degree: np.ndarray,
    occupied_now: np.ndarray,
    goals: np.ndarray,
) -> bool:
    """Can the agent at ``leader_cell`` back away from ``follower_cell``, drawing the follower
    after it, until it reaches a cell with two exits where the two can pass each other?"""
    behind = follower_cell
    ahead = leader_cell
    # A corridor walk visits each cell at most once before it closes a loop; the bound guards it.
    for _ in range(degree.shape[0]):
        count, onward = _exits(ahead, behind, neighbors, degree, occupied_now, goals)
        if count >= 2:
            return True
        if count == 0:
            return False
        behind = ahead
        ahead = onward
        if ahead == follower_cell:
            return False
    return False


@numba.njit(cache=True)
def _prepare(
    agent: int,
    current: np.ndarray,
    next_cells: np.ndarray,
    occupied_now: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    goals: np.ndarray,
    distance: np.ndarray,
    candidates: np.ndarray,
    candidate_count: np.ndarray,
    candidate_next: np.ndarray,
    swap_partner: np.ndarray,
    keys: np.ndarray,
    rng: np.ndarray,
    swap: bool,
    preset: bool,
) -> None:
    """Set up ``agent``'s frame: sorted candidates and, with ``swap``, the swap decision.

    With ``preset`` the caller has already written the agent's candidates, best first, into
    ``candidates[agent, :candidate_count[agent]]`` (CS-PIBT, `cramp.experts.shield`): they are
    kept as they are and only the agent's cursor ``candidate_next`` is rewound.

    The swap technique (Okumura, IJCAI 2023, "Improving LaCAM", Sec. "PIBT with swap") handles
    two agents meeting head-on in a corridor, where plain PIBT pushes the weaker one back and
    forth forever: if pushing cannot resolve the meeting but backing away to a branching cell
    can, the agent reverses its preference order (backs away) and has the other agent follow
    into its cell, so the two reach the branch and pass.
    """
    if preset:
        candidate_next[agent] = 0
    else:
        _fill_candidates(
            agent,
            current,
            neighbors,
            degree,
            distance,
            candidates,
            candidate_count,
            candidate_next,
            keys,
            rng,
        )
    swap_partner[agent] = EMPTY
    if not swap:
        return
    here = current[agent]
    best = candidates[agent, 0]
    partner = EMPTY
    blocker = occupied_now[best]
    if (
        blocker != EMPTY
        and blocker != agent
        and next_cells[blocker] == EMPTY
        and _swap_required(
            agent, blocker, here, best, neighbors, degree, occupied_now, goals, distance
        )
        and _swap_possible(best, here, neighbors, degree, occupied_now, goals)
    ):
        partner = blocker
    else:
        # The mirrored case: a neighbour wants to come through our cell while we want to get
        # past it; we lead it out of the corridor instead.
        for k in range(degree[here]):
            cell = neighbors[here, k]
            other = occupied_now[cell]
            if other == EMPTY or cell == best or next_cells[other] != EMPTY:
                continue
            if _swap_required(
                other, agent, cell, here, neighbors, degree, occupied_now, goals, distance
            ) and _swap_possible(cell, here, neighbors, degree, occupied_now, goals):
                partner = other
                break
    if partner != EMPTY:
        swap_partner[agent] = partner
        count = candidate_count[agent]
        for k in range(count // 2):
            a = candidates[agent, k]
            candidates[agent, k] = candidates[agent, count - 1 - k]
            candidates[agent, count - 1 - k] = a


@numba.njit(cache=True)
def _pibt_from(
    root: int,
    current: np.ndarray,
    next_cells: np.ndarray,
    occupied_now: np.ndarray,
    occupied_next: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    goals: np.ndarray,
    distance: np.ndarray,
    candidates: np.ndarray,
    candidate_count: np.ndarray,
    candidate_next: np.ndarray,
    swap_partner: np.ndarray,
    keys: np.ndarray,
    stack: np.ndarray,
    rng: np.ndarray,
    swap: bool,
    preset: bool = False,
) -> bool:
    """PIBT(root) of the paper (Algorithm 1, "PIBT(a_i, a_j)") with the recursion unrolled.

    Each stack frame is an agent that has reserved nothing yet, or whose last reserved cell is
    held by the agent in the frame above, which is being asked to move out. A frame's result
    travels down: success ends every frame below it too, failure makes the frame below try its
    next candidate.
    """
    _prepare(
        root,
        current,
        next_cells,
        occupied_now,
        neighbors,
        degree,
        goals,
        distance,
        candidates,
        candidate_count,
        candidate_next,
        swap_partner,
        keys,
        rng,
        swap,
        preset,
    )
    top = 0
    stack[0] = root
    returning = False
    result = False
    while top >= 0:
        agent = stack[top]
        here = current[agent]
        if returning and result:
            partner = swap_partner[agent]
            # Swap: the partner follows into our cell, provided we got our first (reversed)
            # choice, the partner is still free and this creates no conflict.
            if (
                partner != EMPTY
                and candidate_next[agent] == 1
                and next_cells[partner] == EMPTY
                and occupied_next[here] == EMPTY
                and next_cells[agent] != current[partner]
            ):
                next_cells[partner] = here
                occupied_next[here] = partner
            top -= 1
            continue
        returning = False
        pushed = False
        while candidate_next[agent] < candidate_count[agent]:
            cell = candidates[agent, candidate_next[agent]]
            candidate_next[agent] += 1
            if occupied_next[cell] != EMPTY:
                continue
            occupant = occupied_now[cell]
            # The occupant already moves into our cell: taking its cell would be a swap.
            if occupant != EMPTY and next_cells[occupant] == here:
                continue
            occupied_next[cell] = agent
            next_cells[agent] = cell
            if occupant != EMPTY and cell != here and next_cells[occupant] == EMPTY:
                # Priority inheritance: the occupant must move out before we can move in.
                _prepare(
                    occupant,
                    current,
                    next_cells,
                    occupied_now,
                    neighbors,
                    degree,
                    goals,
                    distance,
                    candidates,
                    candidate_count,
                    candidate_next,
                    swap_partner,
                    keys,
                    rng,
                    swap,
                    preset,
                )
                top += 1
                stack[top] = occupant
                pushed = True
                break
            # The cell is free, our own, or its occupant moves elsewhere (following).
            result = True
            returning = True
            break
        if pushed or returning:
            continue
        # Every candidate failed: stay. A caller that reserved our cell loses it and backtracks
        # to its next candidate.
        occupied_next[here] = agent
        next_cells[agent] = here
        result = False
        returning = True
        top -= 1
    return result


@numba.njit(cache=True)
def pibt_step(
    order: np.ndarray,
    current: np.ndarray,
    next_cells: np.ndarray,
    occupied_now: np.ndarray,
    occupied_next: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    goals: np.ndarray,
    distance: np.ndarray,
    candidates: np.ndarray,
    candidate_count: np.ndarray,
    candidate_next: np.ndarray,
    swap_partner: np.ndarray,
    keys: np.ndarray,
    stack: np.ndarray,
    rng: np.ndarray,
    swap: bool,
    preset: bool = False,
) -> bool:
    """Complete ``next_cells`` into a conflict-free successor of ``current`` (one PIBT step).

    On entry ``occupied_now[c]`` is the agent at cell ``c`` (or EMPTY), and agents fixed by
    constraints already have ``next_cells`` and ``occupied_next`` set; the others hold EMPTY.
    Agents are planned in ``order`` (highest priority first). Returns False when an agent
    visited at the top level finds no cell, which happens only when constraints took its cell
    and every exit: the constraints admit no successor (LaCAM's "generation failed").

    ``neighbors`` is ``int32[V, 4]`` (the first ``degree[v]`` entries are the free neighbours of
    ``v``), ``goals`` the agents' goal cells, ``distance`` ``int32[A, V]`` goal distances; the
    rest is scratch space: ``candidates int32[A, 5]``, ``candidate_count``, ``candidate_next``,
    ``swap_partner``, ``stack`` ``int32[A]``, ``keys float64[5]``, ``rng`` the state of
    `seed_rng`. ``swap`` enables the swap technique (see `_prepare`).

    ``preset`` (default False, PIBT's own greedy order) makes every agent use the candidates the
    caller wrote into ``candidates[a, :candidate_count[a]]`` (best first; its own cell should be
    among them, or the agent can be left without a cell) instead of sorting its neighbours by
    ``distance``. ``neighbors``, ``degree``, ``distance`` and ``goals`` are then read only by the
    swap technique, so with ``swap=False`` they may be placeholders.
    """
    for k in range(order.shape[0]):
        agent = order[k]
        if next_cells[agent] != EMPTY:
            continue
        if not _pibt_from(
            agent,
            current,
            next_cells,
            occupied_now,
            occupied_next,
            neighbors,
            degree,
            goals,
            distance,
            candidates,
            candidate_count,
            candidate_next,
            swap_partner,
            keys,
            stack,
            rng,
            swap,
            preset,
        ):
            return False
    return True
