"""PIBT, Priority Inheritance with Backtracking (Okumura et al., AIJ 2022), as a numba kernel.

PIBT computes one joint step: agents are visited in priority order and each takes the free
neighbouring cell (or its own cell) it likes best. An agent that wants a cell occupied by an
agent without a move yet lends it its priority (*inheritance*): the occupant must move first,
and when it cannot, the requester tries its next-best cell (*backtracking*).

One kernel, `pibt_step`, serves every PIBT of the package; its callers differ only in what they
hand it:

* LaCAM's configuration generator (Okumura, AAAI 2023; `cramp.experts.lacam_pibt.generate`)
  fixes some agents' next cells in advance (the search's constraints), ranks the cells by goal
  distance with a random tie-break, gives each agent the next cell of its guide path as a
  preferred cell (``Scratch.preferred``; space utilisation optimisation, Okumura, "Engineering
  LaCAM*", AAMAS 2024) and turns on the swap technique ("Improving LaCAM", IJCAI 2023).
* The CS-PIBT collision shield (`cramp.experts.shield`) writes every agent's candidate cells
  itself, in the order of a policy's or BFS action preferences (``preset``), with the swap
  technique only when asked (``PIBTShield(swap=True)``).

Cells are flat indices ``row * width + col``. The kernel reads the instance through a `Graph`
and works in a `Scratch` from `make_scratch`, both allocated by the caller, so one step
allocates nothing. The recursion of the paper is an explicit stack because numba's recursion
support is fragile under ``cache=True``.

Conflict model (the ``soft`` rule): two agents may not take the same cell (vertex conflict) nor
exchange cells (swap conflict); an agent may enter the cell its neighbour leaves in the same step
(following), including cycles of three or more agents (rotations).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

__all__ = [
    "EMPTY",
    "Graph",
    "Scratch",
    "make_scratch",
    "pibt_step",
    "random_next",
    "random_unit",
    "seed_rng",
]

EMPTY = -1
"""Marker for "no agent" in the occupancy tables and "no cell yet" in ``next_cells``."""


class Graph(NamedTuple):
    """What `pibt_step` reads of the instance (numba passes the tuple as one argument)."""

    neighbors: np.ndarray
    """int32 ``[V, 4]``: the first ``degree[v]`` entries are the free neighbours of ``v``."""
    degree: np.ndarray
    """int32 ``[V]``."""
    goals: np.ndarray
    """int32 ``[A]``: the agents' goal cells."""
    distance: np.ndarray
    """int32 ``[A, V]``: goal distances."""


class Scratch(NamedTuple):
    """Work arrays of `pibt_step`, from `make_scratch`; the caller fills ``occupied_now`` (and
    ``preferred``, with ``candidates`` / ``candidate_count`` under ``preset``) on entry."""

    occupied_now: np.ndarray
    """int32 ``[V]``: the agent at each cell now, EMPTY elsewhere."""
    occupied_next: np.ndarray
    """int32 ``[V]``: the agent that reserved each cell for the next step, EMPTY elsewhere."""
    candidates: np.ndarray
    """int32 ``[A, 5]``: each agent's candidate cells, best first."""
    candidate_count: np.ndarray
    """int32 ``[A]``: how many of an agent's ``candidates`` are valid."""
    candidate_next: np.ndarray
    """int32 ``[A]``: the next candidate an agent tries."""
    swap_partner: np.ndarray
    """int32 ``[A]``: the agent an agent swaps with (EMPTY: none)."""
    preferred: np.ndarray
    """int32 ``[A]``: a cell an agent takes before every other candidate, EMPTY for none."""
    keys: np.ndarray
    """float64 ``[5]``: sort keys of one agent's candidates."""
    stack: np.ndarray
    """int32 ``[A]``: the unrolled recursion."""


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
def make_scratch(num_agents: int, num_cells: int) -> Scratch:
    """A `Scratch` for ``num_agents`` agents on ``num_cells`` cells: the occupancy tables and
    ``preferred`` EMPTY everywhere (as `pibt_step` leaves the tables when its caller clears the
    reservations), the rest uninitialised."""
    return Scratch(
        np.full(num_cells, EMPTY, dtype=np.int32),
        np.full(num_cells, EMPTY, dtype=np.int32),
        np.empty((num_agents, 5), dtype=np.int32),
        np.empty(num_agents, dtype=np.int32),
        np.empty(num_agents, dtype=np.int32),
        np.empty(num_agents, dtype=np.int32),
        np.full(num_agents, EMPTY, dtype=np.int32),
        np.empty(5, dtype=np.float64),
        np.empty(num_agents, dtype=np.int32),
    )


@numba.njit(cache=True)
def _fill_candidates(
    agent: int,
    current: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    distance: np.ndarray,
    preferred: np.ndarray,
    candidates: np.ndarray,
    keys: np.ndarray,
    rng: np.ndarray,
) -> int:
    """Write ``agent``'s next-cell candidates, best first, and return how many: its preferred
    cell, then the neighbours and its own cell by goal distance with a random tie-break
    (PIBT's greedy choice)."""
    here = current[agent]
    count = degree[here] + 1
    for k in range(count - 1):
        cell = neighbors[here, k]
        candidates[agent, k] = cell
        keys[k] = distance[agent, cell] + random_unit(rng)
        if cell == preferred[agent]:
            keys[k] = -1.0
    candidates[agent, count - 1] = here
    keys[count - 1] = distance[agent, here] + random_unit(rng)
    if here == preferred[agent]:
        keys[count - 1] = -1.0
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
    return count


# The helpers below take the arrays one by one, not as `Graph` / `Scratch`: reading a field of a
# tuple costs numba a reference-count update, which in these per-agent calls made LaCAM's
# search markedly slower. `pibt_step` unpacks the tuples once per step.


@numba.njit(cache=True)
def _exits(
    cell: int,
    came_from: int,
    neighbors: np.ndarray,
    degree: np.ndarray,
    goals: np.ndarray,
    occupied_now: np.ndarray,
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
    goals: np.ndarray,
    distance: np.ndarray,
    occupied_now: np.ndarray,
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
        count, onward = _exits(ahead, behind, neighbors, degree, goals, occupied_now)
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
    goals: np.ndarray,
    occupied_now: np.ndarray,
) -> bool:
    """Can the agent at ``leader_cell`` back away from ``follower_cell``, drawing the follower
    after it, until it reaches a cell with two exits where the two can pass each other?"""
    behind = follower_cell
    ahead = leader_cell
    # A corridor walk visits each cell at most once before it closes a loop; the bound guards it.
    for _ in range(degree.shape[0]):
        count, onward = _exits(ahead, behind, neighbors, degree, goals, occupied_now)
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
def _swap_partner(
    agent: int,
    current: np.ndarray,
    next_cells: np.ndarray,
    neighbors: np.ndarray,
    degree: np.ndarray,
    goals: np.ndarray,
    distance: np.ndarray,
    occupied_now: np.ndarray,
    best: int,
) -> int:
    """The agent ``agent`` swaps with, or EMPTY (the swap technique of Okumura, "Improving
    LaCAM", IJCAI 2023, Sec. "PIBT with swap").

    Two agents meeting head-on in a corridor: plain PIBT pushes the weaker one back and forth
    forever. If pushing cannot resolve the meeting but backing away to a branching cell can,
    the agent reverses its preference order (backs away) and has the other agent follow into
    its cell, so the two reach the branch and pass. The partner is the holder of ``best`` (the
    agent's best cell) in that case; or, when the agent wants to move, a neighbour that will
    want to come through its cell from one step behind (the agent leads it out of the corridor).
    """
    here = current[agent]
    blocker = occupied_now[best]
    if (
        blocker != EMPTY
        and blocker != agent
        and next_cells[blocker] == EMPTY
        and _swap_required(
            agent, blocker, here, best, neighbors, degree, goals, distance, occupied_now
        )
        and _swap_possible(best, here, neighbors, degree, goals, occupied_now)
    ):
        return blocker
    if best != here:
        for k in range(degree[here]):
            other = occupied_now[neighbors[here, k]]
            if (
                other != EMPTY
                and current[other] != best
                and _swap_required(
                    other, agent, here, best, neighbors, degree, goals, distance, occupied_now
                )
                and _swap_possible(best, here, neighbors, degree, goals, occupied_now)
            ):
                return other
    return EMPTY


@numba.njit(cache=True)
def pibt_step(
    order: np.ndarray,
    current: np.ndarray,
    next_cells: np.ndarray,
    graph: Graph,
    scratch: Scratch,
    rng: np.ndarray,
    swap: bool,
    preset: bool = False,
) -> bool:
    """Complete ``next_cells`` into a conflict-free successor of ``current`` (one PIBT step).

    On entry ``scratch.occupied_now[c]`` is the agent at cell ``c`` (or EMPTY), and agents fixed
    by constraints already have ``next_cells`` and ``scratch.occupied_next`` set; the others
    hold EMPTY. Agents are planned in ``order`` (highest priority first). Returns False when an
    agent visited at the top level finds no cell, which happens only when constraints took its
    cell and every exit: the constraints admit no successor (LaCAM's "generation failed"). After
    a successful step ``occupied_next`` marks exactly the agents' next cells; the caller clears
    it.

    Without ``preset`` (PIBT's own greedy order) an agent's candidates are
    ``scratch.preferred[a]`` first (EMPTY: no preferred cell), then its neighbours and its own
    cell by ``graph.distance``, ties broken by ``rng`` (the state of `seed_rng`). ``preset``
    makes every agent use the candidates the caller wrote into
    ``scratch.candidates[a, :candidate_count[a]]`` instead (best first; its own cell should be
    among them, or the agent can be left without a cell); ``graph`` is then read only by the
    swap technique, so with ``swap=False`` it may hold placeholders. ``swap`` enables the swap
    technique (see `_swap_partner`).

    Each agent visited at the top level runs PIBT(a) of the paper (Algorithm 1) with the
    recursion unrolled. Each stack frame is an agent that has reserved nothing yet, or whose
    last reserved cell is held by the agent in the frame above, which is being asked to move
    out. A frame's result travels down: success ends every frame below it too, failure makes
    the frame below try its next candidate.
    """
    neighbors, degree, goals, distance = graph
    (
        occupied_now,
        occupied_next,
        candidates,
        candidate_count,
        candidate_next,
        swap_partner,
        preferred,
        keys,
        stack,
    ) = scratch
    for k in range(order.shape[0]):
        root = order[k]
        if next_cells[root] != EMPTY:
            continue
        top = 0
        stack[0] = root
        fresh = True  # the frame on top has not been set up yet
        returning = False
        result = False
        while top >= 0:
            agent = stack[top]
            here = current[agent]
            if fresh:
                # The frame's candidates (the caller's with ``preset``, else sorted here) and,
                # with ``swap``, its swap partner, whose presence reverses the candidates.
                fresh = False
                if not preset:
                    candidate_count[agent] = _fill_candidates(
                        agent, current, neighbors, degree, distance, preferred, candidates, keys,
                        rng,
                    )
                candidate_next[agent] = 0
                swap_partner[agent] = EMPTY
                if swap:
                    partner = _swap_partner(
                        agent, current, next_cells, neighbors, degree, goals, distance,
                        occupied_now, candidates[agent, 0],
                    )
                    if partner != EMPTY:
                        swap_partner[agent] = partner
                        count = candidate_count[agent]
                        for j in range(count // 2):
                            cell = candidates[agent, j]
                            candidates[agent, j] = candidates[agent, count - 1 - j]
                            candidates[agent, count - 1 - j] = cell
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
                    top += 1
                    stack[top] = occupant
                    fresh = True
                    pushed = True
                    break
                # The cell is free, our own, or its occupant moves elsewhere (following).
                result = True
                returning = True
                break
            if pushed or returning:
                continue
            # Every candidate failed: stay. A caller that reserved our cell loses it and
            # backtracks to its next candidate.
            occupied_next[here] = agent
            next_cells[agent] = here
            result = False
            returning = True
            top -= 1
        if not result:
            return False
    return True
