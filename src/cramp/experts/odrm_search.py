"""The ODrM* search core: recursive M* with operator decomposition (paper III-C).

Written from Wagner & Choset, "Subdimensional expansion for multirobot path planning" (AIJ 2015:
M*, collision sets, backpropagation, recursive M*) and Ferner, Wagner & Choset, "ODrM*: optimal
multirobot path planning in low dimensional search spaces" (ICRA 2013: operator decomposition).

Cost model (sum of costs, see `cramp.experts.solution`): every agent pays 1 per step until its
*last* arrival at its goal. To keep the search graph time-free and still exact, a search state
is ``(positions, debts)``: ``debts[i]`` counts the free waits agent ``i`` has taken on its goal
since it arrived. Staying on the goal costs 0 and adds 1 to the debt; leaving the goal costs
``1 + debt`` (the waits become paid); any other step costs 1. A path's cost is then exactly the
sum of last-arrival times, and the heuristic "sum of BFS distances" is consistent. A state
``(p, d, g)`` is pruned when a state ``(p, d', g')`` with ``g' + sum(max(0, d'_i - d_i)) <= g``
was reached in the same query: each debt is repaid at most once, so the other state can finish
every continuation at no higher cost. This also keeps the search finite when a sub-problem has
no solution, although the debts are unbounded.

(A finite alternative, letting agents "lock" on their goal for free, was tried and dropped: the
locked branches look cheapest and must be exhausted before an agent steps aside, which made
32-agent instances several times slower.)

Search structure (one `Subplanner` per set of agents, shared through `SearchContext`):

* A state whose collision set is empty expands to one successor: every agent follows its
  individual optimal policy (steepest BFS descent, then stay on the goal).
* A collision set is a tuple of disjoint agent sets. For every set that is a proper subset of
  the planner's agents, the successor takes the next step of the *sub-planner* for exactly those
  agents (rM*: the sub-problem is solved recursively, ignoring all other agents, and its policy
  is cached). Agents outside every set follow their individual policy.
* When one collision set covers all of the planner's agents, the state is expanded in the full
  joint space with operator decomposition: agents are assigned one at a time through
  intermediate nodes, and partial assignments that already collide are pruned.
* A successor that has a vertex or swap conflict is not entered; the conflicting agents are
  merged into the parent's collision set and *backpropagated* to every ancestor that reached
  it, re-opening those states so they expand the colliding agents jointly.
* ``f = g + inflation * h`` (inflated M*): ``inflation = 1`` gives optimal sum of costs,
  ``inflation = e`` a solution within a factor ``e`` of it.
"""

from __future__ import annotations

import heapq
import time
from itertools import count

from cramp.experts.odrm_grid import GridTables

CollisionSet = tuple[frozenset[int], ...]
Cells = tuple[int, ...]
Debts = tuple[int, ...]
StateKey = tuple[Cells, Debts]

_EMPTY: CollisionSet = ()
_DEADLINE_CHECK_EVERY = 128


class SearchTimeout(Exception):
    """The shared deadline passed inside some (sub-)search."""


def merge_collisions(base: CollisionSet, extra: CollisionSet) -> CollisionSet:
    """Union of two collision sets; overlapping agent sets are merged (rM* rule)."""
    sets = list(base)
    for new in extra:
        merged = set(new)
        kept = []
        for old in sets:
            if old & merged:
                merged |= old
            else:
                kept.append(old)
        sets = [*kept, frozenset(merged)]
    return tuple(sorted(sets, key=min))


def is_subcollection(extra: CollisionSet, base: CollisionSet) -> bool:
    """True when every set of ``extra`` lies inside one set of ``base`` (nothing new to learn)."""
    return all(any(new <= old for old in base) for new in extra)


class SearchContext:
    """What all sub-planners of one ODrM* call share: tables, inflation, deadline, counters."""

    def __init__(self, tables: GridTables, inflation: float, deadline: float):
        self.tables = tables
        self.inflation = float(inflation)
        self.deadline = deadline
        self.subplanners: dict[frozenset[int], Subplanner] = {}
        self.expansions = 0
        self.queries = 0

    def subplanner(self, agents: frozenset[int]) -> Subplanner:
        planner = self.subplanners.get(agents)
        if planner is None:
            planner = Subplanner(self, tuple(sorted(agents)))
            self.subplanners[agents] = planner
        return planner

    def tick(self) -> None:
        self.expansions += 1
        if self.expansions % _DEADLINE_CHECK_EVERY == 0 and time.perf_counter() > self.deadline:
            raise SearchTimeout


class _State:
    """A standard M* node: every agent of the planner has a cell and a goal-wait debt.

    ``collisions`` and ``backprop`` describe the graph and persist across queries of one
    sub-planner; ``g``, ``parent`` and ``version`` belong to the query numbered ``epoch``.
    """

    __slots__ = (
        "pos",
        "debts",
        "key",
        "h",
        "collisions",
        "backprop",
        "g",
        "parent",
        "epoch",
        "version",
    )

    def __init__(self, pos: Cells, debts: Debts, h: int):
        self.pos = pos
        self.debts = debts
        self.key = (pos, debts)
        self.h = h
        self.collisions: CollisionSet = _EMPTY
        self.backprop: set[_State] = set()
        self.g = 0
        self.parent: _State | None = None
        self.epoch = -1
        self.version = 0


class _Partial:
    """An operator-decomposition intermediate node: agents ``< len(cells)`` already moved."""

    __slots__ = ("origin", "cells", "g", "h")

    def __init__(self, origin: _State, cells: Cells, g: int, h: int):
        self.origin = origin
        self.cells = cells
        self.g = g
        self.h = h


class _Finish:
    """A heap entry: ``state`` plus its cached path reaches the goals at cost ``total``."""

    __slots__ = ("state", "total")

    def __init__(self, state: _State, total: int):
        self.state = state
        self.total = total


class Subplanner:
    """(OD)rM* over one fixed set of agents, ignoring every other agent.

    `next_step` is the planner's policy (the best joint move from a state, cached along every
    path found); the top-level planner uses `search` directly and reads the whole path.
    """

    def __init__(self, context: SearchContext, agents: tuple[int, ...]):
        self.ctx = context
        self.agents = agents
        self.size = len(agents)
        tables = context.tables
        self.goals = tuple(tables.goals[a] for a in agents)
        self.distance = [tables.distance[a] for a in agents]
        self.policy = [tables.policy[a] for a in agents]
        self.local = {agent: i for i, agent in enumerate(agents)}
        self.states: dict[StateKey, _State] = {}
        # Policy cache: state key -> (next cells, cost-to-go along the cached path), or None
        # when no path exists from that state.
        self.cached_policy: dict[StateKey, tuple[Cells, int] | None] = {}
        # Cached states whose path never leaves a goal, by positions: their plan costs the
        # same for any debts, so it stays the best plan for every state with the same
        # positions and debts at least as large (see `_reusable_step`).
        self.debt_free: dict[Cells, list[Debts]] = {}
        self.epoch = 0
        self._open: list = []
        self._order = count()
        self._reached: dict[Cells, list[_State]] = {}

    # ----------------------------------------------------------------------------- states
    def _state(self, pos: Cells, debts: Debts) -> _State:
        key = (pos, debts)
        state = self.states.get(key)
        if state is None:
            state = _State(pos, debts, sum(d[c] for d, c in zip(self.distance, pos, strict=True)))
            self.states[key] = state
        return state

    def _step(self, pos: Cells, debts: Debts, new: Cells) -> tuple[int, Debts]:
        """Cost of the joint move ``pos -> new`` and the debts after it."""
        cost = 0
        new_debts = []
        for cur, nxt, debt, goal in zip(pos, new, debts, self.goals, strict=True):
            if cur == goal:
                if nxt == goal:
                    new_debts.append(debt + 1)
                    continue
                cost += 1 + debt
            else:
                cost += 1
            new_debts.append(0)
        return cost, tuple(new_debts)

    def _push(self, node: _State | _Partial, g: int, h: int) -> None:
        if isinstance(node, _State):
            node.version += 1
            version = node.version
        else:
            version = 0
        heapq.heappush(
            self._open, (g + self.ctx.inflation * h, h, -next(self._order), version, node)
        )

    def _relax(self, succ: _State, g: int, parent: _State) -> None:
        if succ.epoch == self.epoch and g >= succ.g:
            return
        bucket = self._reached.get(succ.pos)
        if bucket is None:
            bucket = self._reached[succ.pos] = []
        for other in bucket:
            if other is not succ and other.g + _excess(other.debts, succ.debts) <= g:
                # Dominated: ``other`` stands for it in the graph, including backpropagation.
                other.backprop.add(parent)
                if other.collisions:
                    self._backprop(parent, other.collisions)
                return
        if succ.epoch != self.epoch:
            bucket.append(succ)
        succ.epoch = self.epoch
        succ.g = g
        succ.parent = parent
        self._push(succ, g, succ.h)
        cached = self.cached_policy.get(succ.key)
        if cached is not None:
            # An earlier query already found a path from here: its cost-to-go makes the state a
            # goal candidate with f = g + cost (never below a lower bound, so still optimal at
            # inflation 1), which ends later queries of this sub-planner early.
            total = g + cached[1]
            heapq.heappush(self._open, (total, 0, -next(self._order), 0, _Finish(succ, total)))

    # ----------------------------------------------------------------------- backpropagation
    def _backprop(self, state: _State, collisions: CollisionSet) -> None:
        work = [(state, collisions)]
        while work:
            node, extra = work.pop()
            if is_subcollection(extra, node.collisions):
                continue
            node.collisions = merge_collisions(node.collisions, extra)
            if node.epoch == self.epoch:
                self._push(node, node.g, node.h)  # re-open: it must expand the new agents jointly
            for ancestor in node.backprop:
                work.append((ancestor, node.collisions))

    def _conflicts(self, pos: Cells, new: Cells) -> CollisionSet:
        """Vertex and swap conflicts of the joint move ``pos -> new`` as agent pairs."""
        pairs: list[frozenset[int]] = []
        seen: dict[int, int] = {}
        for i, cell in enumerate(new):
            j = seen.setdefault(cell, i)
            if j != i:
                pairs.append(frozenset((self.agents[i], self.agents[j])))
        start_of = {cell: i for i, cell in enumerate(pos)}
        for i, (cur, nxt) in enumerate(zip(pos, new, strict=True)):
            if cur != nxt:
                partner = start_of.get(nxt)
                if partner is not None and partner > i and new[partner] == cur:
                    pairs.append(frozenset((self.agents[i], self.agents[partner])))
        return merge_collisions(_EMPTY, tuple(pairs)) if pairs else _EMPTY

    # ----------------------------------------------------------------------------- expansion
    def _expand(self, state: _State) -> None:
        collisions = state.collisions
        if any(len(group) == self.size for group in collisions):
            self._expand_partial(state, (), state.g, state.h)
            return
        pos, debts = state.pos, state.debts
        new = [self.policy[i][cell] for i, cell in enumerate(pos)]
        for group in collisions:
            members = [self.local[a] for a in sorted(group)]
            step = self.ctx.subplanner(group).next_step(
                tuple(pos[i] for i in members), tuple(debts[i] for i in members)
            )
            if step is None:
                return  # the sub-problem has no solution from here: a dead end for now
            for i, cell in zip(members, step, strict=True):
                new[i] = cell
        new_pos = tuple(new)
        conflicts = self._conflicts(pos, new_pos)
        if conflicts:
            self._backprop(state, conflicts)
            return
        cost, new_debts = self._step(pos, debts, new_pos)
        succ = self._state(new_pos, new_debts)
        succ.backprop.add(state)
        if succ.collisions:
            self._backprop(state, succ.collisions)
        self._relax(succ, state.g + cost, state)

    def _expand_partial(self, origin: _State, cells: Cells, g: int, h: int) -> None:
        """Operator decomposition: choose the move of agent ``len(cells)`` only."""
        k = len(cells)
        pos = origin.pos
        cur = pos[k]
        on_goal = cur == self.goals[k]
        leave_cost = 1 + origin.debts[k] if on_goal else 1
        dist = self.distance[k]
        h_rest = h - dist[cur]
        last = k == self.size - 1
        for nxt in self.ctx.tables.neighbors[cur]:
            if nxt in cells:
                continue  # vertex conflict with an agent already moved
            if nxt != cur:
                j = _index_or_minus(pos, nxt)
                if 0 <= j < k and cells[j] == cur:
                    continue  # swap with an agent already moved
            step_cost = 0 if on_goal and nxt == cur else leave_cost
            new_cells = (*cells, nxt)
            if last:
                _, new_debts = self._step(pos, origin.debts, new_cells)
                succ = self._state(new_cells, new_debts)
                succ.backprop.add(origin)
                self._relax(succ, g + step_cost, origin)
            else:
                new_h = h_rest + dist[nxt]
                self._push(_Partial(origin, new_cells, g + step_cost, new_h), g + step_cost, new_h)

    # -------------------------------------------------------------------------------- search
    def search(self, pos: Cells, debts: Debts) -> list[_State] | None:
        """Best path (list of states, start first) from ``(pos, debts)`` to all goals, or None."""
        self.epoch += 1
        self._open = []
        start = self._state(pos, debts)
        self._reached = {pos: [start]}
        start.epoch = self.epoch
        start.g = 0
        start.parent = None
        self._push(start, 0, start.h)
        goals = self.goals
        ctx = self.ctx
        while self._open:
            _, _, _, version, node = heapq.heappop(self._open)
            ctx.tick()
            if isinstance(node, _Partial):
                if node.origin.epoch == self.epoch:
                    self._expand_partial(node.origin, node.cells, node.g, node.h)
                continue
            if isinstance(node, _Finish):
                state = node.state
                if (
                    state.epoch == self.epoch
                    and state.g + self._reaching(state.key)[1] == node.total
                ):
                    return self._path_to(state) + self._cached_continuation(state)
                continue
            if version != node.version:
                continue  # stale entry: the state was re-pushed with a lower g or re-opened
            if node.pos == goals:
                return self._path_to(node)
            self._expand(node)
        return None

    @staticmethod
    def _path_to(state: _State) -> list[_State]:
        path = []
        walk: _State | None = state
        while walk is not None:
            path.append(walk)
            walk = walk.parent
        path.reverse()
        return path

    def _reaching(self, key: StateKey) -> tuple[Cells, int]:
        """The cached (next cells, cost to go) of a state known to reach the goals."""
        cached = self.cached_policy[key]
        assert cached is not None, key
        return cached

    def _cached_continuation(self, state: _State) -> list[_State]:
        """The states after ``state`` on its cached path to the goals."""
        out = []
        while state.pos != self.goals:
            next_cells = self._reaching(state.key)[0]
            _, debts = self._step(state.pos, state.debts, next_cells)
            state = self._state(next_cells, debts)
            out.append(state)
        return out

    def next_step(self, pos: Cells, debts: Debts) -> Cells | None:
        """rM* policy of this agent set: the next joint cells from ``(pos, debts)``."""
        key = (pos, debts)
        if key not in self.cached_policy:
            reused = self._reusable_step(pos, debts)
            if reused is not None:
                return reused
            self.ctx.queries += 1
            path = self.search(pos, debts)
            if path is None:
                self.cached_policy[key] = None
            else:
                self._cache_path(path)
        cached = self.cached_policy[key]
        return None if cached is None else cached[0]

    def _cache_path(self, path: list[_State]) -> None:
        """Remember the next step and cost-to-go of every state on a found path."""
        self.cached_policy[path[-1].key] = (path[-1].pos, 0)  # at the goals: stay for free
        cost_to_go = 0
        leaves_goal = False
        for here, there in zip(reversed(path[:-1]), reversed(path[1:]), strict=True):
            cost_to_go += self._step(here.pos, here.debts, there.pos)[0]
            self.cached_policy[here.key] = (there.pos, cost_to_go)
            leaves_goal = leaves_goal or any(
                cur == goal != nxt
                for cur, nxt, goal in zip(here.pos, there.pos, self.goals, strict=True)
            )
            if not leaves_goal:
                self.debt_free.setdefault(here.pos, []).append(here.debts)

    def _reusable_step(self, pos: Cells, debts: Debts) -> Cells | None:
        """Next step of a cached goal-leave-free plan from ``pos`` with debts <= ``debts``.

        For debts ``d >= d'`` every plan costs at least as much as under ``d'``, and a plan
        that never leaves a goal costs the same under both, so it stays optimal (or within
        the inflation factor) from ``(pos, d)``. The top-level search queries sub-planners
        from states that differ from cached ones only in grown debts, so this saves searches.
        """
        for cached_debts in self.debt_free.get(pos, ()):
            if all(a <= b for a, b in zip(cached_debts, debts, strict=True)):
                return self._reaching((pos, cached_debts))[0]
        return None


def _excess(debts: Debts, other: Debts) -> int:
    """Most that ``debts`` can cost beyond ``other`` later: each agent repays a debt once."""
    return sum(a - b for a, b in zip(debts, other, strict=True) if a > b)


def _index_or_minus(cells: Cells, cell: int) -> int:
    try:
        return cells.index(cell)
    except ValueError:
        return -1
