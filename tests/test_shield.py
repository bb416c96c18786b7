"""Tests of the CS-PIBT collision shield (cramp.experts.shield)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cramp.envs.rules import (
    ACTION_DELTAS,
    OUTCOME_COLLISION_AGENT,
    collision_system_code,
    resolve_moves,
)
from cramp.experts.shield import PIBTShield, bfs_preferences, preferences_from_scores
from cramp.experts.validation import validate
from cramp.instances import random_instance

SYSTEMS = ("priority", "soft")
UP, DOWN, LEFT, RIGHT, STAY = 1, 2, 3, 4, 0


def _grid(rows: list[str]) -> np.ndarray:
    return np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)


def _one_env(rows: list[str], system: str, **kwargs) -> tuple[PIBTShield, np.ndarray]:
    grid = _grid(rows)[None]
    sizes = np.array([grid.shape[1]]), np.array([grid.shape[2]])
    return PIBTShield(grid, *sizes, system, **kwargs), grid


def _prefs(*rows: list[int]) -> np.ndarray:
    """Preferences of one env: each agent's listed actions first, the rest in index order."""
    out = []
    for row in rows:
        out.append(list(row) + [a for a in range(5) if a not in row])
    return np.array([out], dtype=np.int64)


def _batch(num_envs: int, seed: int, max_size: int = 12, max_agents: int = 24):
    """A batch of random instances of different map sizes (and densities 0-0.3) with the same
    agent count, padded into one obstacles array whose padding is free (so a kernel reading
    past an env's map would be caught). Small maps come out crowded."""
    rng = np.random.default_rng(seed)
    num_agents = int(rng.integers(1, max_agents + 1))
    instances = []
    while len(instances) < num_envs:
        height, width = (int(v) for v in rng.integers(2, max_size + 1, size=2))
        density = float(rng.choice([0.0, 0.1, 0.2, 0.3]))
        try:
            instances.append(random_instance((height, width), density, num_agents, rng=rng))
        except ValueError:
            continue  # the map cannot hold the agents
    height = max(inst.height for inst in instances)
    width = max(inst.width for inst in instances)
    obstacles = np.zeros((num_envs, height, width), dtype=bool)
    for b, inst in enumerate(instances):
        obstacles[b, : inst.height, : inst.width] = inst.grid
    heights = np.array([inst.height for inst in instances], dtype=np.int64)
    widths = np.array([inst.width for inst in instances], dtype=np.int64)
    starts = np.stack([inst.starts for inst in instances])
    goals = np.stack([inst.goals for inst in instances])
    return obstacles, heights, widths, starts, goals


def _random_preferences(rng: np.random.Generator, num_envs: int, num_agents: int) -> np.ndarray:
    base = np.tile(np.arange(5, dtype=np.int64), (num_envs, num_agents, 1))
    return rng.permuted(base, axis=2)


def _run(system, obstacles, heights, widths, starts, goals, steps, seed, *, greedy=False,
         swap=False):
    """Shield (check off, so the kernel's own output is tested) + env rule for ``steps`` steps;
    returns the trajectory. Asserts every step executes without a single failed move."""
    code = collision_system_code(system)
    shield = PIBTShield(obstacles, heights, widths, system, check=False, swap=swap)
    shield.reset(starts, goals)
    rng = np.random.default_rng(seed)
    positions = starts
    trajectory = [positions]
    for _ in range(steps):
        if greedy:
            preferences = bfs_preferences(positions, goals, shield, rng)
        else:
            preferences = _random_preferences(rng, *positions.shape[:2])
        actions = shield.step(positions, goals, preferences)
        assert actions.dtype == np.int64 and actions.shape == positions.shape[:2]
        new_positions, outcome = resolve_moves(positions, actions, obstacles, heights, widths, code)
        failed = np.argwhere(outcome >= OUTCOME_COLLISION_AGENT)
        assert failed.size == 0, f"{system}: failed moves at (env, agent) {failed.tolist()}"
        # Every action was executed as given.
        np.testing.assert_array_equal(new_positions, positions + ACTION_DELTAS[actions])
        positions = new_positions
        trajectory.append(positions)
    return np.stack(trajectory)


@pytest.mark.parametrize("system", SYSTEMS)
@pytest.mark.parametrize("seed", range(6))
def test_random_preferences_never_collide(system: str, seed: int) -> None:
    obstacles, heights, widths, starts, goals = _batch(24, seed, max_agents=40 if seed % 2 else 10)
    _run(system, obstacles, heights, widths, starts, goals, steps=25, seed=seed)


@pytest.mark.parametrize("system", SYSTEMS)
def test_dense_maps_never_collide(system: str) -> None:
    # Agents on (almost) every free cell of small maps: most moves must be pushes or stays.
    instances = [
        random_instance(6, 0.2, 27, rng=np.random.default_rng(s)) for s in range(30)
    ] + [random_instance(5, 0.0, 24, rng=np.random.default_rng(s)) for s in range(30)]
    obstacles = np.zeros((len(instances), 6, 6), dtype=bool)
    for b, inst in enumerate(instances):
        obstacles[b, : inst.height, : inst.width] = inst.grid
    heights = np.array([inst.height for inst in instances])
    widths = np.array([inst.width for inst in instances])
    starts = np.stack([inst.starts[:24] for inst in instances])
    goals = np.stack([inst.goals[:24] for inst in instances])
    trajectory = _run(system, obstacles, heights, widths, starts, goals, steps=30, seed=1)
    assert np.any(trajectory[1:] != trajectory[:-1])  # something moved


@pytest.mark.parametrize("system", SYSTEMS)
def test_greedy_preferences_on_pico_sized_maps(system: str) -> None:
    instances = [random_instance(20, 0.3, 64, rng=np.random.default_rng(s)) for s in range(10)]
    obstacles = np.stack([inst.grid for inst in instances])
    sizes = np.full(10, 20), np.full(10, 20)
    starts = np.stack([inst.starts for inst in instances])
    goals = np.stack([inst.goals for inst in instances])
    trajectory = _run(system, obstacles, *sizes, starts, goals, steps=60, seed=3, greedy=True)
    # The shield makes progress: more agents on their goals than at the start.
    on_goal = np.all(trajectory == goals[None], axis=3).sum(axis=(1, 2))
    assert on_goal[-1] > on_goal[0] + 100


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    system=st.sampled_from(SYSTEMS),
    num_envs=st.integers(1, 6),
    swap=st.booleans(),
    greedy=st.booleans(),
)
def test_property_zero_collisions_and_pibt_step_is_conflict_free(seed, system, num_envs, swap,
                                                                 greedy):
    obstacles, heights, widths, starts, goals = _batch(num_envs, seed, max_size=7, max_agents=30)
    trajectory = _run(system, obstacles, heights, widths, starts, goals, steps=12, seed=seed,
                      swap=swap, greedy=greedy)
    # Each env's executed path has no vertex or swap conflict (following, rotations allowed).
    for b in range(num_envs):
        grid = obstacles[b, : heights[b], : widths[b]]
        instance = type("I", (), {"grid": grid, "starts": starts[b], "goals": goals[b]})
        report = validate(instance, trajectory[:, b], require_goals=False)
        assert report.ok, str(report)


@pytest.mark.parametrize("system", SYSTEMS)
def test_priority_inheritance_pushes_agent_out_of_corridor(system: str) -> None:
    # Agent 0 rests on its goal inside a dead-end corridor; agent 1, below it, must leave
    # through the corridor. Agent 1 (off its goal) outranks agent 0 (on its goal) and wants up:
    # agent 0 inherits its priority, cannot stay (agent 1 reserved its cell) nor swap, and is
    # pushed up out of the corridor; agent 1 follows (0 has the lower index: fine under both).
    rows = [
        "...",
        "#.#",
        "#.#",
    ]
    shield, grid = _one_env(rows, system, check=False)
    positions = np.array([[[1, 1], [2, 1]]])
    goals = np.array([[[1, 1], [0, 0]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, bfs_preferences(positions, goals, shield, 0))
    np.testing.assert_array_equal(actions, [[UP, UP]])
    priorities = shield.priorities[0]
    assert priorities[1] > priorities[0]
    code = collision_system_code(system)
    sizes = np.array([3]), np.array([3])
    positions, outcome = resolve_moves(positions, actions, grid, *sizes, code)
    assert not np.any(outcome >= OUTCOME_COLLISION_AGENT)
    # Agent 1 pushes on; agent 0 would rather go back down (a swap) or stay (reserved), so it
    # steps aside to its next preference, right, and agent 1 leaves the corridor.
    actions = shield.step(positions, goals, _prefs([DOWN, STAY, RIGHT], [UP]))
    np.testing.assert_array_equal(actions, [[RIGHT, UP]])
    positions, outcome = resolve_moves(positions, actions, grid, *sizes, code)
    assert not np.any(outcome >= OUTCOME_COLLISION_AGENT)
    np.testing.assert_array_equal(positions, [[[0, 2], [0, 1]]])


@pytest.mark.parametrize("system", SYSTEMS)
def test_backtracking_when_the_pushed_agent_is_stuck(system: str) -> None:
    # Agent 0 sits in a dead end at (0, 0); agent 1 prefers left (into it), then down. Agent 0
    # cannot move anywhere but into agent 1's cell (a swap), so agent 1 backtracks to down.
    shield, _ = _one_env(["...", "#.#"], system, check=False)
    positions = np.array([[[0, 0], [0, 1]]])
    goals = np.array([[[0, 0], [1, 1]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, _prefs([STAY], [LEFT, DOWN, STAY]))
    np.testing.assert_array_equal(actions, [[STAY, DOWN]])


def test_following_allowed_under_soft() -> None:
    # A train: agent 0 behind agent 1, both want right. Under soft, the follower moves too.
    shield, _ = _one_env(["...."], "soft", check=False)
    positions = np.array([[[0, 0], [0, 1]]])
    goals = np.array([[[0, 2], [0, 3]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, _prefs([RIGHT], [RIGHT]))
    np.testing.assert_array_equal(actions, [[RIGHT, RIGHT]])


def test_train_with_higher_index_leader_stalls_follower_under_priority() -> None:
    # Same train under priority: agent 0 acts first and finds agent 1's cell still held, so the
    # shield turns its move into a stay; the leader moves.
    shield, grid = _one_env(["...."], "priority", check=False)
    positions = np.array([[[0, 0], [0, 1]]])
    goals = np.array([[[0, 2], [0, 3]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, _prefs([RIGHT], [RIGHT]))
    np.testing.assert_array_equal(actions, [[STAY, RIGHT]])
    # With the leader at the lower index, both move under priority as well.
    shield.reset(positions[:, ::-1], goals[:, ::-1])
    actions = shield.step(positions[:, ::-1], goals[:, ::-1], _prefs([RIGHT], [RIGHT]))
    np.testing.assert_array_equal(actions, [[RIGHT, RIGHT]])


def test_train_stall_cascades_to_later_followers_under_priority() -> None:
    # Agents 1, 0, 2 in a row left to right (2 leads, 1 at the back), all want right. Agent 0's
    # move is blocked by agent 2 (not moved yet at 0's turn); agent 1 then finds 0 still there.
    shield, _ = _one_env(["....."], "priority", check=False)
    positions = np.array([[[0, 1], [0, 0], [0, 2]]])
    goals = np.array([[[0, 3], [0, 2], [0, 4]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, _prefs([RIGHT], [RIGHT], [RIGHT]))
    np.testing.assert_array_equal(actions, [[STAY, STAY, RIGHT]])


@pytest.mark.parametrize(("system", "expected"), [("soft", [UP, RIGHT, DOWN, LEFT]),
                                                  ("priority", [STAY] * 4)])
def test_rotation(system: str, expected: list[int]) -> None:
    # Four agents round a 2x2 block, each preferring the next cell counter-clockwise: PIBT plans
    # the rotation; soft executes it, priority cannot (every target is held at its turn).
    shield, _ = _one_env(["..", ".."], system, check=False)
    positions = np.array([[[1, 0], [0, 0], [0, 1], [1, 1]]])
    goals = np.array([[[0, 0], [0, 1], [1, 1], [1, 0]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, _prefs([UP], [RIGHT], [DOWN], [LEFT]))
    np.testing.assert_array_equal(actions, [expected])


def test_moves_off_the_env_map_are_dropped_even_into_free_padding() -> None:
    # Env 0's map is 2x2 inside a 3x3 array whose padding is free: down and right lead off it.
    obstacles = np.zeros((2, 3, 3), dtype=bool)
    shield = PIBTShield(obstacles, np.array([2, 3]), np.array([2, 3]), "soft", check=False)
    positions = np.array([[[1, 1]], [[1, 1]]])
    goals = np.array([[[0, 0]], [[0, 0]]])
    shield.reset(positions, goals)
    preferences = np.array([[[DOWN, RIGHT, STAY, UP, LEFT]], [[DOWN, RIGHT, STAY, UP, LEFT]]])
    actions = shield.step(positions, goals, preferences)
    np.testing.assert_array_equal(actions, [[STAY], [DOWN]])


def test_obstacle_moves_are_dropped() -> None:
    shield, _ = _one_env([".#."], "priority", check=False)
    positions = np.array([[[0, 0]]])
    goals = np.array([[[0, 0]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, np.array([[[RIGHT, UP, DOWN, LEFT, STAY]]]))
    np.testing.assert_array_equal(actions, [[STAY]])


def test_priorities_grow_off_goal_and_reset_on_goal() -> None:
    # 1x5 corridor: 5 free cells, so a start at distance d starts at d / 6.
    shield, _ = _one_env(["....."], "soft")
    positions = np.array([[[0, 0], [0, 4]]])
    goals = np.array([[[0, 2], [0, 4]]])
    shield.reset(positions, goals)
    np.testing.assert_allclose(shield.priorities, [[2 / 6, 0.0]])
    preferences = _prefs([STAY], [STAY])
    shield.step(positions, goals, preferences)
    shield.step(positions, goals, preferences)
    np.testing.assert_allclose(shield.priorities, [[2 / 6 + 2, 0.0]])
    # Agent 0 arrives: back to its starting value.
    shield.step(np.array([[[0, 2], [0, 4]]]), goals, preferences)
    np.testing.assert_allclose(shield.priorities, [[2 / 6, 0.0]])


def test_equal_priorities_plan_lower_index_first() -> None:
    # Agents 0 and 1 start at the same distance and both want the middle cell: agent 0 gets it.
    shield, _ = _one_env(["..."], "soft", check=False)
    positions = np.array([[[0, 0], [0, 2]]])
    goals = np.array([[[0, 2], [0, 0]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, _prefs([RIGHT], [LEFT]))
    np.testing.assert_array_equal(actions, [[RIGHT, STAY]])
    # With agent 1 farther from its goal it outranks agent 0 and wins the cell.
    shield, _ = _one_env(["..."], "soft", check=False)
    positions = np.array([[[0, 0], [0, 2]]])
    goals = np.array([[[0, 1], [0, 0]]])
    shield.reset(positions, goals)
    actions = shield.step(positions, goals, _prefs([RIGHT], [LEFT]))
    np.testing.assert_array_equal(actions, [[STAY, LEFT]])


def test_inactive_envs_stay_and_keep_priorities() -> None:
    obstacles = np.zeros((2, 1, 3), dtype=bool)
    sizes = np.array([1, 1]), np.array([3, 3])
    shield = PIBTShield(obstacles, *sizes, "priority")
    positions = np.array([[[0, 0]], [[0, 0]]])
    goals = np.array([[[0, 2]], [[0, 2]]])
    shield.reset(positions, goals)
    preferences = np.array([[[RIGHT, 0, 1, 2, 3]]] * 2)
    actions = shield.step(positions, goals, preferences, envs=np.array([True, False]))
    np.testing.assert_array_equal(actions, [[RIGHT], [STAY]])
    assert shield.priorities[0, 0] == pytest.approx(2 / 4 + 1)
    assert shield.priorities[1, 0] == pytest.approx(2 / 4)
    # Resetting only env 0 leaves env 1 as it was.
    shield.step(positions, goals, preferences, envs=np.array([False, True]))
    shield.reset(positions, goals, envs=np.array([True, False]))
    np.testing.assert_allclose(shield.priorities, [[2 / 4], [2 / 4 + 1]])


def test_check_pass_counts_no_repairs() -> None:
    obstacles, heights, widths, starts, goals = _batch(16, 11, max_agents=40)
    for system in SYSTEMS:
        shield = PIBTShield(obstacles, heights, widths, system)
        shield.reset(starts, goals)
        rng = np.random.default_rng(0)
        positions = starts
        for _ in range(10):
            actions = shield.step(positions, goals, _random_preferences(rng, *starts.shape[:2]))
            positions, _ = resolve_moves(
                positions, actions, obstacles, heights, widths, collision_system_code(system)
            )
        assert shield.repairs == 0


def test_reset_reuses_distance_maps_for_unchanged_goals() -> None:
    obstacles, heights, widths, starts, goals = _batch(3, 5)
    shield = PIBTShield(obstacles, heights, widths)
    shield.reset(starts, goals)
    first = shield.distances.copy()
    assert np.all(first[np.arange(3)[:, None], np.arange(goals.shape[1]), goals[..., 0],
                        goals[..., 1]] == 0)
    assert not shield.distances.flags.writeable
    shield.reset(starts, goals)
    np.testing.assert_array_equal(shield.distances, first)


def test_bad_arguments_raise_value_error() -> None:
    shield, _ = _one_env(["...", "..."], "priority")
    positions = np.array([[[0, 0], [0, 1]]])
    goals = np.array([[[1, 0], [1, 1]]])
    good = _prefs([STAY], [STAY])
    with pytest.raises(ValueError, match="not reset"):
        shield.step(positions, goals, good)
    with pytest.raises(ValueError, match="collision_system"):
        PIBTShield(np.zeros((1, 2, 2), bool), np.array([2]), np.array([2]), "hard")
    with pytest.raises(ValueError, match="heights"):
        PIBTShield(np.zeros((1, 2, 2), bool), np.array([3]), np.array([2]))
    with pytest.raises(ValueError, match="obstacles"):
        PIBTShield(np.zeros((1, 2, 2), int), np.array([2]), np.array([2]))
    with pytest.raises(ValueError, match="share"):
        shield.reset(np.array([[[0, 0], [0, 0]]]), goals)
    with pytest.raises(ValueError, match="off"):
        shield.reset(np.array([[[0, 0], [2, 0]]]), goals)
    shield.reset(positions, goals)
    before = shield.priorities
    with pytest.raises(ValueError, match="permutation"):
        shield.step(positions, goals, np.array([[[0, 1, 2, 3, 4], [0, 0, 2, 3, 4]]]))
    with pytest.raises(ValueError, match="permutation"):
        shield.step(positions, goals, np.array([[[0, 1, 2, 3, 5], [0, 1, 2, 3, 4]]]))
    with pytest.raises(ValueError, match="share"):
        shield.step(np.array([[[0, 1], [0, 1]]]), goals, good)
    with pytest.raises(ValueError, match="preferences must have shape"):
        shield.step(positions, goals, good[:, :, :4])
    np.testing.assert_array_equal(shield.priorities, before)  # errors change nothing
    shield.step(positions, goals, good)  # and the shield still works
    with pytest.raises(ValueError, match="reach"):
        cut, _ = _one_env([".#."], "soft")
        cut.reset(np.array([[[0, 0]]]), np.array([[[0, 2]]]))


def test_bfs_preferences_follow_distances_with_seeded_random_ties() -> None:
    # 5x5 map, agent 0 in the middle, goal in a corner: up and left both shorten the path.
    # Agent 1 at (4, 2) must go round the obstacle at (4, 3): up, then stay, then left, then
    # the blocked moves (right into the obstacle, down off the map) in random order.
    shield, _ = _one_env(["....."] * 4 + ["...#."], "priority")
    positions = np.array([[[2, 2], [4, 2]]])
    goals = np.array([[[0, 0], [4, 4]]])
    shield.reset(positions, goals)
    seen = set()
    for seed in range(20):
        preferences = bfs_preferences(positions, goals, shield, seed)
        assert preferences.dtype == np.int64 and preferences.shape == (1, 2, 5)
        first = preferences[0, 0]
        assert set(first[:2].tolist()) == {UP, LEFT}
        assert first[2] == STAY and set(first[3:].tolist()) == {DOWN, RIGHT}
        seen.add(tuple(first[:2].tolist()))
        second = preferences[0, 1]
        assert second[:3].tolist() == [UP, STAY, LEFT]
        assert set(second[3:].tolist()) == {RIGHT, DOWN}
        np.testing.assert_array_equal(preferences, bfs_preferences(positions, goals, shield, seed))
    assert len(seen) == 2  # both tie orders occur
    # Raw maps give the same answer as the shield.
    np.testing.assert_array_equal(
        bfs_preferences(positions, goals, shield.distances, 3),
        bfs_preferences(positions, goals, shield, 3),
    )
    with pytest.raises(ValueError, match="goals"):
        bfs_preferences(positions, goals[:, ::-1], shield, 0)
    with pytest.raises(ValueError, match="rng"):
        bfs_preferences(positions, goals, shield, "seed")


def test_preferences_from_scores_descending_stable() -> None:
    scores = np.array([[[0.1, 0.5, 0.5, -1.0, 0.2], [1.0, 1.0, 1.0, 1.0, 1.0]]])
    preferences = preferences_from_scores(scores)
    assert preferences.dtype == np.int64
    np.testing.assert_array_equal(preferences, [[[1, 2, 4, 0, 3], [0, 1, 2, 3, 4]]])
    np.testing.assert_array_equal(
        preferences_from_scores(np.array([[[np.nan, 0.0, 1.0, 2.0, 3.0]]])), [[[4, 3, 2, 1, 0]]]
    )
    with pytest.raises(ValueError, match="scores"):
        preferences_from_scores(np.zeros((2, 3, 4)))


@pytest.mark.parametrize("system", SYSTEMS)
def test_swap_passes_head_on_agents_through_a_pocket(system: str) -> None:
    # Two agents must exchange the ends of a corridor with one side pocket. Plain PIBT pushes
    # the lower-priority agent back and forth forever; with the swap technique one backs into
    # the pocket's junction with the other following, and they pass.
    grid = _grid(["###.###", "......."])[None]
    sizes = np.array([2]), np.array([7])
    starts = np.array([[[1, 0], [1, 6]]])
    goals = np.array([[[1, 6], [1, 0]]])
    solved = {}
    for swap in (False, True):
        trajectory = _run(system, grid, *sizes, starts, goals, steps=64, seed=0, greedy=True,
                          swap=swap)
        at_goal = np.all(trajectory == goals[None], axis=(2, 3))
        solved[swap] = bool(at_goal.any())
    assert solved == {False: False, True: True}


@pytest.mark.parametrize("system", SYSTEMS)
@pytest.mark.parametrize("seed", range(3))
def test_swap_never_collides_on_crowded_maps(system: str, seed: int) -> None:
    obstacles, heights, widths, starts, goals = _batch(16, seed, max_agents=40)
    _run(system, obstacles, heights, widths, starts, goals, steps=25, seed=seed, greedy=True,
         swap=True)
    _run(system, obstacles, heights, widths, starts, goals, steps=25, seed=seed, swap=True)


def test_swap_must_be_a_bool() -> None:
    grid = _grid(["..."])[None]
    with pytest.raises(ValueError, match="swap"):
        PIBTShield(grid, np.array([1]), np.array([3]), "soft", swap="yes")
