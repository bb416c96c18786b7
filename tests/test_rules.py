"""Collision systems (cramp.envs.rules, Paper III-A/B): hand-made cases for every conflict rule in
shared/notes/collision-rules.md, equality with slow pure-Python references on hypothesis cases,
and the invariants that must hold after any step."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cramp.envs.rules import (
    ACTION_DELTAS,
    OUTCOME_COLLISION_AGENT,
    OUTCOME_COLLISION_BOUNDS,
    OUTCOME_COLLISION_OBSTACLE,
    OUTCOME_MOVED,
    OUTCOME_STAY,
    PRIORITY,
    SOFT,
    collision_system_code,
    resolve_moves,
)

STAY, UP, DOWN, LEFT, RIGHT = range(5)
AGENT, OBST, BOUNDS, MOVED = (
    OUTCOME_COLLISION_AGENT, OUTCOME_COLLISION_OBSTACLE, OUTCOME_COLLISION_BOUNDS, OUTCOME_MOVED
)
DELTAS = [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)]


# --------------------------------------------------------------------------------------------
# Slow, obviously-correct references: one env, Python lists, the rules exactly as worded.


def _static_outcome(cell, action, grid, height, width):
    """Target of an action and the outcome if only the map mattered."""
    if action == STAY:
        return cell, OUTCOME_STAY
    target = (cell[0] + DELTAS[action][0], cell[1] + DELTAS[action][1])
    if not (0 <= target[0] < height and 0 <= target[1] < width):
        return cell, BOUNDS
    if grid[target[0]][target[1]]:
        return cell, OBST
    return target, MOVED


def reference_priority(cells, actions, grid, height, width):
    """Agents act one after another; a move needs a free, in-map cell nobody stands on now."""
    cells = [tuple(c) for c in cells]
    outcome = []
    for i, action in enumerate(actions):
        target, result = _static_outcome(cells[i], action, grid, height, width)
        if result == MOVED and target in cells:
            result = AGENT
        elif result == MOVED:
            cells[i] = target
        outcome.append(result)
    return cells, outcome


def reference_soft(cells, actions, grid, height, width):
    """(1) static failures stay, (2) swappers stay, (3) claims resolved until nothing changes."""
    cells = [tuple(c) for c in cells]
    targets, outcome = [], []
    for i, action in enumerate(actions):
        target, result = _static_outcome(cells[i], action, grid, height, width)
        targets.append(target)
        outcome.append(result)
    moving = [result == MOVED for result in outcome]
    for i in range(len(cells)):
        for j in range(i + 1, len(cells)):
            if moving[i] and moving[j] and targets[i] == cells[j] and targets[j] == cells[i]:
                moving[i] = moving[j] = False
                outcome[i] = outcome[j] = AGENT
    changed = True
    while changed:
        changed = False
        claims: dict[tuple[int, int], list[int]] = {}
        for i in range(len(cells)):
            claims.setdefault(targets[i] if moving[i] else cells[i], []).append(i)
        for claimed, agents in claims.items():
            if len(agents) < 2:
                continue
            stayers = [i for i in agents if not moving[i]]
            assert len(stayers) <= 1, f"two stayers claim {claimed}: {stayers}"
            keeper = stayers[0] if stayers else min(agents)
            for i in agents:
                if i != keeper:
                    moving[i] = False
                    outcome[i] = AGENT
                    changed = True
    new_cells = [targets[i] if moving[i] else cells[i] for i in range(len(cells))]
    return new_cells, outcome


REFERENCES = {PRIORITY: reference_priority, SOFT: reference_soft}


# --------------------------------------------------------------------------------------------
# Helpers


def parse_map(rows: list[str]) -> np.ndarray:
    return np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)


def step_one(grid_rows, cells, actions, system):
    """Resolve one step of a single env given as text rows ('#' obstacle)."""
    grid = parse_map(grid_rows)
    new, outcome = resolve_moves(
        np.array([cells], dtype=np.int64).reshape(1, len(cells), 2),
        np.array([actions], dtype=np.int64),
        grid[None],
        np.array([grid.shape[0]]),
        np.array([grid.shape[1]]),
        system,
    )
    return [tuple(map(int, c)) for c in new[0]], [int(o) for o in outcome[0]]


def check_invariants(positions, actions, new_positions, outcome, obstacles, heights, widths):
    """Everything that must hold after any step in either system."""
    num_envs, num_agents = actions.shape
    for b in range(num_envs):
        h, w = int(heights[b]), int(widths[b])
        new_cells = [tuple(map(int, c)) for c in new_positions[b]]
        old_cells = [tuple(map(int, c)) for c in positions[b]]
        assert len(set(new_cells)) == num_agents, f"env {b}: two agents share a cell"
        for i, (r, c) in enumerate(new_cells):
            assert 0 <= r < h and 0 <= c < w, f"env {b} agent {i} off map"
            assert not obstacles[b, r, c], f"env {b} agent {i} on obstacle"
            assert abs(r - old_cells[i][0]) + abs(c - old_cells[i][1]) <= 1
        index_of = {cell: i for i, cell in enumerate(old_cells)}
        for i in range(num_agents):
            j = index_of.get(new_cells[i])
            if j is not None and j != i:
                assert new_cells[j] != old_cells[i], f"env {b}: agents {i} and {j} swapped"
            action = int(actions[b, i])
            target = (old_cells[i][0] + DELTAS[action][0], old_cells[i][1] + DELTAS[action][1])
            code = int(outcome[b, i])
            if action == STAY:
                assert code == OUTCOME_STAY and new_cells[i] == old_cells[i]
            elif code == MOVED:
                assert new_cells[i] == target
            else:
                assert new_cells[i] == old_cells[i], f"env {b} agent {i}: failed but moved"
                in_map = 0 <= target[0] < h and 0 <= target[1] < w
                expected = AGENT if in_map and not obstacles[b, target[0], target[1]] else (
                    OBST if in_map else BOUNDS
                )
                assert code == expected, f"env {b} agent {i}: outcome {code}, want {expected}"


# --------------------------------------------------------------------------------------------
# Hand-made cases: every row of the table in collision-rules.md, in both systems.

BOTH = pytest.mark.parametrize("system", [PRIORITY, SOFT], ids=["priority", "soft"])


@BOTH
def test_vertex_conflict_lowest_index_wins(system):
    new, outcome = step_one(["..."], [(0, 0), (0, 2)], [RIGHT, LEFT], system)
    assert new == [(0, 1), (0, 2)] and outcome == [MOVED, AGENT]
    # Indices swapped: the agent coming from the right now has index 0 and wins.
    new, outcome = step_one(["..."], [(0, 2), (0, 0)], [LEFT, RIGHT], system)
    assert new == [(0, 1), (0, 0)] and outcome == [MOVED, AGENT]


@BOTH
def test_swap_both_stay(system):
    new, outcome = step_one(["..", ".."], [(0, 0), (0, 1)], [RIGHT, LEFT], system)
    assert new == [(0, 0), (0, 1)] and outcome == [AGENT, AGENT]
    new, outcome = step_one(["..", ".."], [(0, 0), (1, 0)], [DOWN, UP], system)
    assert new == [(0, 0), (1, 0)] and outcome == [AGENT, AGENT]


@BOTH
def test_train_with_leader_of_lower_index_moves(system):
    new, outcome = step_one(["..."], [(0, 1), (0, 0)], [RIGHT, RIGHT], system)
    assert new == [(0, 2), (0, 1)] and outcome == [MOVED, MOVED]


def test_train_with_leader_of_higher_index_priority_blocks_follower():
    new, outcome = step_one(["..."], [(0, 0), (0, 1)], [RIGHT, RIGHT], PRIORITY)
    assert new == [(0, 0), (0, 2)] and outcome == [AGENT, MOVED]


def test_train_with_leader_of_higher_index_soft_moves():
    new, outcome = step_one(["..."], [(0, 0), (0, 1)], [RIGHT, RIGHT], SOFT)
    assert new == [(0, 1), (0, 2)] and outcome == [MOVED, MOVED]


@BOTH
@pytest.mark.parametrize("order", [[0, 1, 2], [2, 1, 0], [1, 2, 0]])
def test_train_into_obstacle_all_stay(system, order):
    cells = [[(0, 0), (0, 1), (0, 2)][k] for k in order]
    new, outcome = step_one(["...#"], cells, [RIGHT] * 3, system)
    assert new == cells
    # The leader (at column 2) hits the obstacle; its followers are blocked by agents.
    assert outcome == [OBST if cell == (0, 2) else AGENT for cell in cells]


ROTATION_CELLS = [(0, 0), (0, 1), (1, 1), (1, 0)]
ROTATION_ACTIONS = [RIGHT, DOWN, LEFT, UP]


def test_rotation_priority_blocked():
    new, outcome = step_one(["..", ".."], ROTATION_CELLS, ROTATION_ACTIONS, PRIORITY)
    assert new == ROTATION_CELLS and outcome == [AGENT] * 4


def test_rotation_soft_moves():
    new, outcome = step_one(["..", ".."], ROTATION_CELLS, ROTATION_ACTIONS, SOFT)
    assert new == [(0, 1), (1, 1), (1, 0), (0, 0)] and outcome == [MOVED] * 4


@BOTH
def test_bent_train_behind_an_obstacle_stays(system):
    cells = [(0, 0), (0, 1), (1, 0)]
    actions = [RIGHT, DOWN, UP]  # agent 1 runs into the obstacle; 0 and then 2 queue behind it
    new, outcome = step_one(["..", ".#"], cells, actions, system)
    assert new == cells and outcome == [AGENT, OBST, AGENT]


@BOTH
def test_stayer_keeps_its_cell(system):
    new, outcome = step_one(["..."], [(0, 0), (0, 1)], [RIGHT, STAY], system)
    assert new == [(0, 0), (0, 1)] and outcome == [AGENT, OUTCOME_STAY]


@BOTH
def test_queue_behind_stayer_cascades(system):
    cells = [(0, 0), (0, 1), (0, 2), (0, 3)]
    new, outcome = step_one(["...."], cells, [RIGHT, RIGHT, RIGHT, STAY], system)
    assert new == cells and outcome == [AGENT, AGENT, AGENT, OUTCOME_STAY]


def test_claim_on_a_cell_whose_occupant_leaves():
    # Agents 0 (from the left) and 1 (from above) both claim (1, 1); agent 2 leaves it rightwards.
    rows = ["...", "...", "..."]
    cells = [(1, 0), (0, 1), (1, 1)]
    actions = [RIGHT, DOWN, RIGHT]
    # priority: 0 and 1 act while 2 still stands there.
    assert step_one(rows, cells, actions, PRIORITY) == (
        [(1, 0), (0, 1), (1, 2)], [AGENT, AGENT, MOVED])
    # soft: 2 leaves, the lowest claimant 0 follows it, 1 stays.
    assert step_one(rows, cells, actions, SOFT) == ([(1, 1), (0, 1), (1, 2)], [MOVED, AGENT, MOVED])


@BOTH
def test_claim_on_a_cell_whose_occupant_is_reverted(system):
    # As above, but 2 runs into an obstacle and stays: it keeps its cell, both claimants stay.
    rows = ["...", "..#", "..."]
    cells = [(1, 0), (0, 1), (1, 1)]
    new, outcome = step_one(rows, cells, [RIGHT, DOWN, RIGHT], system)
    assert new == cells and outcome == [AGENT, AGENT, OBST]


def test_soft_cascade_through_a_lost_claim_counts_each_agent_once():
    # Agents 2 and 3 claim (1, 2); the lower index 2 wins, 3 stays, and the train queued behind 3
    # (agent 1, then agent 0) is pushed out in turn: three agent collisions, one per agent.
    rows = ["....", "....", "...."]
    cells = [(0, 0), (0, 1), (2, 2), (0, 2)]
    actions = [RIGHT, RIGHT, UP, DOWN]  # 0 -> (0,1), 1 -> (0,2), 2 -> (1,2), 3 -> (1,2)
    new, outcome = step_one(rows, cells, actions, SOFT)
    assert new == [(0, 0), (0, 1), (1, 2), (0, 2)]
    assert outcome == [AGENT, AGENT, MOVED, AGENT]


@BOTH
def test_bounds_and_obstacle_outcomes(system):
    new, outcome = step_one([".#", ".."], [(0, 0), (1, 1)], [UP, UP], system)
    assert new == [(0, 0), (1, 1)] and outcome == [BOUNDS, OBST]
    new, outcome = step_one(["..", ".."], [(0, 0), (1, 1)], [LEFT, RIGHT], system)
    assert outcome == [BOUNDS, BOUNDS]
    new, outcome = step_one(["..", ".."], [(0, 0), (1, 1)], [DOWN, STAY], system)
    assert new == [(1, 0), (1, 1)] and outcome == [MOVED, OUTCOME_STAY]


@BOTH
def test_padding_behaves_as_off_the_map(system):
    obstacles = np.zeros((2, 3, 3), dtype=bool)  # env 0 is 3x3; env 1 is 2x2 padded to 3x3
    positions = np.array([[[1, 1], [2, 2]], [[1, 1], [0, 1]]])
    actions = np.array([[DOWN, UP], [DOWN, RIGHT]])
    new, outcome = resolve_moves(positions, actions, obstacles, np.array([3, 2]),
                                 np.array([3, 2]), system)
    assert new.tolist() == [[[2, 1], [1, 2]], [[1, 1], [0, 1]]]
    assert outcome.tolist() == [[MOVED, MOVED], [BOUNDS, BOUNDS]]


# --------------------------------------------------------------------------------------------
# Bad input


def _ok_args():
    return dict(positions=np.array([[[0, 0], [0, 1]]]), actions=np.array([[0, 0]]),
                obstacles=np.zeros((1, 2, 3), dtype=bool), heights=np.array([2]),
                widths=np.array([3]), system=SOFT)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(actions=np.array([[0, 5]])), r"actions\[0, 1\] = 5: env 0, agent 1"),
        (dict(actions=np.array([[-1, 0]])), r"actions\[0, 0\] = -1"),
        (dict(positions=np.array([[[0, 0], [2, 1]]])), r"agent 1 is off the map at cell \(2, 1\)"),
        (dict(positions=np.array([[[0, 0], [0, -1]]])), r"agent 1 is off the map"),
        (dict(widths=np.array([1])), r"agent 1 is off the map at cell \(0, 1\)"),
        (dict(obstacles=np.array([[[False, True, False], [False] * 3]])),
         r"agent 1 is on an obstacle at \(0, 1\)"),
        (dict(positions=np.array([[[0, 1], [0, 1]]])), r"agents 0 and 1 share cell \(0, 1\)"),
        (dict(actions=np.array([0, 0])), r"actions must have shape \[B, A\]"),
        (dict(positions=np.array([[0, 0], [0, 1]])), r"positions must have shape \[B, A, 2\]"),
        (dict(obstacles=np.zeros((2, 3), dtype=bool)), r"obstacles must have shape"),
        (dict(heights=np.array([3])), r"heights\[0\] = 3: env 0's map size must lie in 1..2"),
        (dict(widths=np.array([0])), r"widths\[0\] = 0"),
        (dict(heights=np.array([2, 2])), r"heights must have shape \[B\]"),
        (dict(system=2), r"collision system code must be 0 or 1"),
        (dict(system="block_both"), r"collision_system must be one of \['priority', 'soft'\]"),
    ],
)
def test_bad_input_is_named(change, message):
    args = _ok_args() | change
    with pytest.raises(ValueError, match=message):
        resolve_moves(**args)


def test_system_names():
    assert collision_system_code("priority") == PRIORITY
    assert collision_system_code("soft") == SOFT
    assert collision_system_code(SOFT) == SOFT
    with pytest.raises(ValueError):
        collision_system_code(True)


def test_action_deltas_table():
    assert ACTION_DELTAS.dtype == np.int64
    assert ACTION_DELTAS.tolist() == [[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]]
    assert not ACTION_DELTAS.flags.writeable


# --------------------------------------------------------------------------------------------
# Property-based: kernel == reference, batched == single env, invariants over several steps.


@st.composite
def batches(draw):
    """A batch of 1-3 envs with maps of different sizes (padded with random junk), A agents."""
    num_agents = draw(st.integers(0, 10))
    num_envs = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    density = draw(st.sampled_from([0.0, 0.2, 0.5]))
    rng = np.random.default_rng(seed)
    sizes = []
    for _ in range(num_envs):
        h = draw(st.integers(max(1, -(-num_agents // 7)), 6))
        w = draw(st.integers(max(1, -(-num_agents // h)), 7))  # h * w >= num_agents
        sizes.append((h, w))
    grid_h = max(h for h, _ in sizes)
    grid_w = max(w for _, w in sizes)
    # Padding gets random obstacles and free cells: it must behave as off-map either way.
    obstacles = rng.random((num_envs, grid_h, grid_w)) < 0.5
    positions = np.zeros((num_envs, num_agents, 2), dtype=np.int64)
    for b, (h, w) in enumerate(sizes):
        cells = rng.permutation(h * w)
        occupied = cells[:num_agents]
        grid = rng.random(h * w) < density
        grid[occupied] = False
        obstacles[b, :h, :w] = grid.reshape(h, w)
        positions[b, :, 0] = occupied // w
        positions[b, :, 1] = occupied % w
    heights = np.array([h for h, _ in sizes], dtype=np.int64)
    widths = np.array([w for _, w in sizes], dtype=np.int64)
    steps = draw(st.integers(1, 4))
    actions = rng.integers(0, 5, size=(steps, num_envs, num_agents))
    return positions, actions, obstacles, heights, widths


@given(batches(), st.sampled_from([PRIORITY, SOFT]))
def test_kernel_matches_reference_and_keeps_invariants(batch, system):
    positions, action_seq, obstacles, heights, widths = batch
    for actions in action_seq:
        new, outcome = resolve_moves(positions, actions, obstacles, heights, widths, system)
        assert new.dtype == np.int64 and new.shape == positions.shape
        assert outcome.dtype == np.int8 and outcome.shape == actions.shape
        check_invariants(positions, actions, new, outcome, obstacles, heights, widths)
        for b in range(len(positions)):
            h, w = int(heights[b]), int(widths[b])
            grid = obstacles[b, :h, :w].tolist()
            ref_cells, ref_outcome = REFERENCES[system](
                positions[b].tolist(), actions[b].tolist(), grid, h, w
            )
            assert [tuple(map(int, c)) for c in new[b]] == ref_cells, f"env {b}"
            assert outcome[b].tolist() == ref_outcome, f"env {b}"
            # Batched equals single env (with this env's own unpadded map).
            single_new, single_outcome = resolve_moves(
                positions[b:b + 1], actions[b:b + 1], obstacles[b:b + 1, :h, :w],
                heights[b:b + 1], widths[b:b + 1], system,
            )
            np.testing.assert_array_equal(single_new[0], new[b])
            np.testing.assert_array_equal(single_outcome[0], outcome[b])
        positions = new


@given(st.integers(0, 2**32 - 1), st.sampled_from([PRIORITY, SOFT]))
def test_crowded_maps_match_reference(seed, system):
    """Dense crowds (most cells occupied) exercise long trains, cycles and cascades."""
    rng = np.random.default_rng(seed)
    h, w = 4, 5
    num_agents = int(rng.integers(12, 19))
    cells = rng.permutation(h * w)[:num_agents]
    positions = np.stack([cells // w, cells % w], axis=-1)[None]
    obstacles = np.zeros((1, h, w), dtype=bool)
    for _ in range(5):
        actions = rng.integers(0, 5, size=(1, num_agents))
        new, outcome = resolve_moves(positions, actions, obstacles, np.array([h]),
                                     np.array([w]), system)
        check_invariants(positions, actions, new, outcome, obstacles, np.array([h]),
                         np.array([w]))
        ref_cells, ref_outcome = REFERENCES[system](positions[0].tolist(), actions[0].tolist(),
                                                    obstacles[0].tolist(), h, w)
        assert [tuple(map(int, c)) for c in new[0]] == ref_cells
        assert outcome[0].tolist() == ref_outcome
        positions = new


def test_soft_long_cycle_moves():
    """A ring of 8 agents round a 3x3 block with an obstacle in the middle rotates under soft."""
    ring = [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 1), (2, 0), (1, 0)]
    actions = [RIGHT, RIGHT, DOWN, DOWN, LEFT, LEFT, UP, UP]
    new, outcome = step_one(["...", ".#.", "..."], ring, actions, SOFT)
    assert new == ring[1:] + ring[:1] and outcome == [MOVED] * 8
    new, outcome = step_one(["...", ".#.", "..."], ring, actions, PRIORITY)
    assert new == ring and outcome == [AGENT] * 8
