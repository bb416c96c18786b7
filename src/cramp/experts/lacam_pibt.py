"""LaCAM's configuration generator: PIBT with swap and guide paths, as one numba kernel.

PIBT (Okumura et al., AIJ 2022) computes one joint step. Agents are visited in priority order;
each takes the free neighbouring cell (or its own) that is best for it. An agent that wants a
cell held by an agent without a move yet lends it its priority: that agent must move out first,
and when it cannot, the first agent tries its next cell (backtracking). The recursion of the
paper runs on an explicit stack.

"Best" is the goal distance with a random tie-break, with two refinements from Okumura's
"Improving LaCAM" (IJCAI 2023) and "Engineering LaCAM*" (AAMAS 2024):

* **Swap.** Two agents meeting head-on in a corridor: when pushing the other agent ahead cannot
  let them pass, but backing away to a cell with two exits can, the agent reverses its
  preference order and pulls the other agent into its cell.
* **Guide paths** (space utilisation optimisation, `cramp.experts.lacam_guide`). An agent
  standing on its guide path prefers the path's next cell to every other cell, which spreads
  agents over the map instead of sending all of them down the same shortest corridors.

Unlike `cramp.experts.pibt` (the CS-PIBT shield's kernel, which takes caller-given preferences),
this kernel is specialised for the search: priorities come from the search node, candidate
cells from the distance table and the guide, and the search's constraints are applied first.

Cells are flat indices; EMPTY marks "no agent" / "no cell yet". Conflicts: vertex and swap
conflicts are forbidden, following and rotations are allowed (the ``soft`` rule).
"""

from __future__ import annotations

import numba
import numpy as np

from cramp.experts.pibt import EMPTY, random_unit

__all__ = ["generate", "guide_lookup", "make_scratch"]


@numba.njit(cache=True)
def guide_lookup(guide_keys: np.ndarray, guide_next: np.ndarray, key: np.int64) -> int:
    """The guide's next cell for ``key = agent * V + cell`` (open addressing), or EMPTY."""
    size = guide_keys.shape[0]
    if size <= 1:
        return EMPTY
    mask = size - 1
    slot = (key * np.int64(0x9E3779B1)) & mask
    while True:
        stored = guide_keys[slot]
        if stored == key:
            return guide_next[slot]
        if stored == -1:
            return EMPTY
        slot = (slot + 1) & mask


@numba.njit(cache=True)
def _fill(
    agent: int,
    current: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    distance: np.ndarray,
    guide_keys: np.ndarray,
    guide_next: np.ndarray,
    candidates: np.ndarray,
    count: np.ndarray,
    cursor: np.ndarray,
    keys: np.ndarray,
    rng: np.ndarray,
) -> None:
    """Sorted candidate cells of ``agent``: the guide's next cell first, then by goal distance
    with a random tie-break; its own cell competes like any neighbour."""
    here = current[agent]
    n = degree[here] + 1
    preferred = guide_lookup(guide_keys, guide_next, np.int64(agent) * neighbors.shape[0] + here)
    for k in range(n - 1):
        cell = neighbors[here, k]
        candidates[agent, k] = cell
        keys[k] = distance[agent, cell] + random_unit(rng)
        if cell == preferred:
            keys[k] = -1.0
    candidates[agent, n - 1] = here
    keys[n - 1] = distance[agent, here] + random_unit(rng)
    if here == preferred:
        keys[n - 1] = -1.0
    for k in range(1, n):
        cell = candidates[agent, k]
        key = keys[k]
        j = k - 1
        while j >= 0 and keys[j] > key:
            keys[j + 1] = keys[j]
            candidates[agent, j + 1] = candidates[agent, j]
            j -= 1
        keys[j + 1] = key
        candidates[agent, j + 1] = cell
    count[agent] = n
    cursor[agent] = 0


@numba.njit(cache=True)
def _open_exits(
    cell: int,
    came_from: int,
    neighbors: np.ndarray,
    degree: np.ndarray,
    occupied_now: np.ndarray,
    goals: np.ndarray,
) -> tuple[int, int]:
    """How many neighbours of ``cell`` other than ``came_from`` could take an agent stepping
    aside (a dead end held by an agent resting on its goal does not count), and one of them."""
    exits = 0
    onward = EMPTY
    for k in range(degree[cell]):
        other = neighbors[cell, k]
        if other == came_from:
            continue
        occupant = occupied_now[other]
        if degree[other] == 1 and occupant != EMPTY and goals[occupant] == other:
            continue
        exits += 1
        onward = other
    return exits, onward


@numba.njit(cache=True)
def _needs_swap(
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
    """Would ``pusher`` pushing ``puller`` along a corridor toward its own goal fail to let the
    two pass? Walk the push while it brings ``pusher`` closer: a cell with two exits means the
    puller can step aside. At the end, a swap is needed when the puller still wants to come
    back and the pusher still wants to go on (or rests on its goal)."""
    behind = pusher_cell
    ahead = puller_cell
    while distance[pusher, ahead] < distance[pusher, behind]:
        exits, onward = _open_exits(ahead, behind, neighbors, degree, occupied_now, goals)
        if exits >= 2:
            return False
        if exits == 0:
            break
        behind = ahead
        ahead = onward
    return distance[puller, behind] < distance[puller, ahead] and (
        distance[pusher, behind] == 0 or distance[pusher, ahead] < distance[pusher, behind]
    )


@numba.njit(cache=True)
def _can_swap(
    pusher_cell: int,
    puller_cell: int,
    neighbors: np.ndarray,
    degree: np.ndarray,
    occupied_now: np.ndarray,
    goals: np.ndarray,
) -> bool:
    """Can the agent at ``puller_cell`` back away from ``pusher_cell``, drawing the other
    after it, until it reaches a cell with two exits where they can pass?"""
    behind = pusher_cell
    ahead = puller_cell
    for _ in range(degree.shape[0]):
        exits, onward = _open_exits(ahead, behind, neighbors, degree, occupied_now, goals)
        if exits >= 2:
            return True
        if exits == 0:
            return False
        behind = ahead
        ahead = onward
        if ahead == pusher_cell:
            return False
    return False


@numba.njit(cache=True)
def _swap_partner(
    agent: int,
    current: np.ndarray,
    next_cells: np.ndarray,
    occupied_now: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    goals: np.ndarray,
    distance: np.ndarray,
    candidates: np.ndarray,
) -> int:
    """The agent to swap with (or EMPTY): the holder of our best cell, when pushing it cannot
    resolve the meeting but pulling can; or, when we want to move, a neighbour that will want
    to come through our cell from one step behind (it is led out of the corridor)."""
    here = current[agent]
    best = candidates[agent, 0]
    blocker = occupied_now[best]
    if (
        blocker != EMPTY
        and blocker != agent
        and next_cells[blocker] == EMPTY
        and _needs_swap(
            agent, blocker, here, best, neighbors, degree, occupied_now, goals, distance
        )
        and _can_swap(best, here, neighbors, degree, occupied_now, goals)
    ):
        return blocker
    if best != here:
        for k in range(degree[here]):
            other = occupied_now[neighbors[here, k]]
            if (
                other != EMPTY
                and current[other] != best
                and _needs_swap(
                    other, agent, here, best, neighbors, degree, occupied_now, goals, distance
                )
                and _can_swap(best, here, neighbors, degree, occupied_now, goals)
            ):
                return other
    return EMPTY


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
    guide_keys: np.ndarray,
    guide_next: np.ndarray,
    candidates: np.ndarray,
    count: np.ndarray,
    cursor: np.ndarray,
    partner: np.ndarray,
    keys: np.ndarray,
    rng: np.ndarray,
    swap: bool,
) -> None:
    _fill(
        agent, current, neighbors, degree, distance, guide_keys, guide_next,
        candidates, count, cursor, keys, rng,
    )
    partner[agent] = EMPTY
    if not swap:
        return
    other = _swap_partner(
        agent, current, next_cells, occupied_now, neighbors, degree, goals, distance, candidates
    )
    if other != EMPTY:
        partner[agent] = other
        n = count[agent]
        for k in range(n // 2):
            cell = candidates[agent, k]
            candidates[agent, k] = candidates[agent, n - 1 - k]
            candidates[agent, n - 1 - k] = cell


@numba.njit(cache=True)
def _pibt(
    root: int,
    current: np.ndarray,
    next_cells: np.ndarray,
    occupied_now: np.ndarray,
    occupied_next: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    goals: np.ndarray,
    distance: np.ndarray,
    guide_keys: np.ndarray,
    guide_next: np.ndarray,
    candidates: np.ndarray,
    count: np.ndarray,
    cursor: np.ndarray,
    partner: np.ndarray,
    keys: np.ndarray,
    stack: np.ndarray,
    rng: np.ndarray,
    swap: bool,
) -> bool:
    """PIBT(root) with the recursion unrolled: each stack frame is an agent asking the agent in
    the frame above it to leave the cell it reserved; results travel down the stack."""
    _prepare(
        root, current, next_cells, occupied_now, neighbors, degree, goals, distance,
        guide_keys, guide_next, candidates, count, cursor, partner, keys, rng, swap,
    )
    top = 0
    stack[0] = root
    returning = False
    result = False
    while top >= 0:
        agent = stack[top]
        here = current[agent]
        if returning and result:
            other = partner[agent]
            # Swap: pull the partner into our cell, provided we took our first (reversed)
            # choice, the partner has no move, our cell is free and no swap conflict arises.
            if (
                other != EMPTY
                and cursor[agent] == 1
                and next_cells[other] == EMPTY
                and occupied_next[here] == EMPTY
                and next_cells[agent] != current[other]
            ):
                next_cells[other] = here
                occupied_next[here] = other
            top -= 1
            continue
        returning = False
        pushed = False
        while cursor[agent] < count[agent]:
            cell = candidates[agent, cursor[agent]]
            cursor[agent] += 1
            if occupied_next[cell] != EMPTY:
                continue
            occupant = occupied_now[cell]
            if occupant != EMPTY and next_cells[occupant] == here:
                continue  # the occupant moves into our cell: taking its cell is a swap
            occupied_next[cell] = agent
            next_cells[agent] = cell
            if occupant != EMPTY and cell != here and next_cells[occupant] == EMPTY:
                _prepare(
                    occupant, current, next_cells, occupied_now, neighbors, degree, goals,
                    distance, guide_keys, guide_next, candidates, count, cursor, partner,
                    keys, rng, swap,
                )
                top += 1
                stack[top] = occupant
                pushed = True
                break
            result = True
            returning = True
            break
        if pushed or returning:
            continue
        # Every candidate failed: stay, which takes the cell back from whoever asked us to go.
        occupied_next[here] = agent
        next_cells[agent] = here
        result = False
        returning = True
        top -= 1
    return result


@numba.njit(cache=True)
def make_scratch(num_agents: int, num_cells: int) -> tuple:
    """Work arrays of `generate` (EMPTY-filled occupancy tables, per-agent candidate rows)."""
    return (
        np.full(num_cells, EMPTY, dtype=np.int32),
        np.full(num_cells, EMPTY, dtype=np.int32),
        np.empty((num_agents, 5), dtype=np.int32),
        np.empty(num_agents, dtype=np.int32),
        np.empty(num_agents, dtype=np.int32),
        np.empty(num_agents, dtype=np.int32),
        np.empty(5, dtype=np.float64),
        np.empty(num_agents, dtype=np.int32),
    )


@numba.njit(cache=True)
def generate(
    order: np.ndarray,
    current: np.ndarray,
    constraint_agents: np.ndarray,
    constraint_cells: np.ndarray,
    num_constraints: int,
    next_cells: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    goals: np.ndarray,
    distance: np.ndarray,
    guide_keys: np.ndarray,
    guide_next: np.ndarray,
    occupied_now: np.ndarray,
    occupied_next: np.ndarray,
    candidates: np.ndarray,
    count: np.ndarray,
    cursor: np.ndarray,
    partner: np.ndarray,
    keys: np.ndarray,
    stack: np.ndarray,
    rng: np.ndarray,
    swap: bool,
) -> bool:
    """Write into ``next_cells`` a successor of ``current`` in which the first
    ``num_constraints`` pairs hold (``constraint_agents[k]`` goes to ``constraint_cells[k]``),
    the other agents planned by PIBT in ``order`` (highest priority first).

    Returns False when the constraints admit no successor: two constrained agents collide, or
    an agent visited at the top level finds no cell (the constraints took its cell and every
    exit). ``occupied_now`` and ``occupied_next`` (``int32[V]``) must be EMPTY everywhere on
    entry and are left so; the other arrays are scratch space from `make_scratch`.
    """
    num_agents = current.shape[0]
    for i in range(num_agents):
        next_cells[i] = EMPTY
        occupied_now[current[i]] = i
    feasible = True
    for k in range(num_constraints):
        agent = constraint_agents[k]
        cell = constraint_cells[k]
        if occupied_next[cell] != EMPTY:
            feasible = False  # two constrained agents on one cell
            break
        occupant = occupied_now[cell]
        if occupant != EMPTY and occupant != agent and next_cells[occupant] == current[agent]:
            feasible = False  # two constrained agents swapping
            break
        next_cells[agent] = cell
        occupied_next[cell] = agent
    if feasible:
        for k in range(num_agents):
            agent = order[k]
            if next_cells[agent] != EMPTY:
                continue
            if not _pibt(
                agent, current, next_cells, occupied_now, occupied_next, neighbors, degree,
                goals, distance, guide_keys, guide_next, candidates, count, cursor, partner,
                keys, stack, rng, swap,
            ):
                feasible = False
                break
    # Every reservation left behind is some agent's next cell, so this clears both tables.
    for i in range(num_agents):
        occupied_now[current[i]] = EMPTY
        if next_cells[i] != EMPTY:
            occupied_next[next_cells[i]] = EMPTY
    return feasible
