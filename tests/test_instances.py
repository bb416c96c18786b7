"""cramp.instances: Instance validation, MovingAI and PRIMAL I/O, random generation."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import cramp
from cramp.distances import bfs_distance_map, connected_components
from cramp.instances import Instance, InstanceError, MapFormatError, random_instance

# A 4x5 map, row 0 at the top:      . . # . .
#                                   . . # . .
#                                   . . . . #
#                                   # . . . .
GRID = np.array(
    [
        [0, 0, 1, 0, 0],
        [0, 0, 1, 0, 0],
        [0, 0, 0, 0, 1],
        [1, 0, 0, 0, 0],
    ],
    dtype=bool,
)
STARTS = [(0, 0), (3, 4), (1, 3)]
GOALS = [(0, 4), (2, 0), (3, 1)]


def small() -> Instance:
    return Instance(GRID, STARTS, GOALS)


@st.composite
def random_instances(draw):
    height = draw(st.integers(2, 12))
    width = draw(st.integers(2, 12))
    density = draw(st.sampled_from([0.0, 0.1, 0.2, 0.3]))
    free = height * width - round(density * height * width)
    num_agents = draw(st.integers(1, max(1, min(free // 3, 20))))
    seed = draw(st.integers(0, 2**32 - 1))
    try:
        return random_instance((height, width), density, num_agents, seed)
    except ValueError:
        # A tiny dense map may leave every free cell in a one-cell pocket; fall back to no walls.
        return random_instance((height, width), 0.0, num_agents, seed)


# -- the Instance type ---------------------------------------------------------------------------


def test_properties_and_read_only_arrays():
    inst = small()
    assert cramp.Instance is Instance
    assert (inst.num_agents, inst.height, inst.width, inst.shape) == (3, 4, 5, (4, 5))
    assert inst.free_cells == 16
    assert inst.obstacle_density == pytest.approx(4 / 20)
    assert inst.grid.dtype == np.bool_ and inst.starts.dtype == np.int64
    np.testing.assert_array_equal(inst.starts, STARTS)
    np.testing.assert_array_equal(inst.goals, GOALS)
    for array in (inst.grid, inst.starts, inst.goals):
        with pytest.raises(ValueError, match="read-only"):
            array[0, 0] = 1
    with pytest.raises(AttributeError):
        inst.grid = GRID


def test_instance_copies_its_inputs():
    grid = GRID.copy()
    starts = np.array(STARTS)
    inst = Instance(grid, starts, GOALS)
    grid[0, 1] = True
    starts[0] = (1, 1)
    assert not inst.grid[0, 1]
    assert tuple(inst.starts[0]) == (0, 0)


def test_equality_hash_and_repr():
    assert small() == small()
    assert hash(small()) == hash(small())
    assert small() != Instance(GRID, STARTS, [(0, 4), (2, 0), (3, 2)])
    assert small() != Instance(GRID, STARTS[:2], GOALS[:2])
    assert small() != "not an instance"
    assert repr(small()) == "Instance(4x5, 3 agents, obstacle density 0.200)"


def test_to_text_draws_starts_and_goals():
    assert small().to_text() == "\n".join(
        [
            "starts      goals",
            "0 . # . .   . . # . 0",
            ". . # 2 .   . . # . .",
            ". . . . #   1 . . . #",
            "# . . . 1   # 2 . . .",
        ]
    )


def test_to_text_pads_multi_digit_ids():
    inst = Instance(
        np.zeros((1, 11), dtype=bool), [(0, c) for c in range(11)], [(0, 10 - c) for c in range(11)]
    )
    lines = inst.to_text().splitlines()
    assert lines[1].startswith(" 0  1  2")
    assert lines[1].endswith("10  9  8  7  6  5  4  3  2  1  0")


def test_dict_round_trip_through_json():
    data = small().to_dict()
    assert data["grid"] == ["..#..", "..#..", "....#", "#...."]
    assert Instance.from_dict(json.loads(json.dumps(data))) == small()


@given(random_instances())
def test_dict_round_trip_random(inst):
    assert Instance.from_dict(inst.to_dict()) == inst


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"grid": None}, "instance dict has no 'grid' key"),
        ({"grid": ["..#", ".."]}, "instance dict 'grid' row 1 has 2 cells, row 0 has 3"),
        ({"grid": ["..x"]}, r"instance dict 'grid' row 0 holds \['x'\]"),
        ({"height": 7}, "instance dict says height 7 but 'grid' has 4"),
    ],
)
def test_from_dict_errors(change, message):
    data = small().to_dict()
    for key, value in change.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    with pytest.raises(InstanceError, match=message):
        Instance.from_dict(data)


@pytest.mark.parametrize(
    ("grid", "starts", "goals", "message"),
    [
        (
            GRID,
            [(0, 0), (4, 1)],
            [(0, 1), (0, 3)],
            r"agent 1 start \(row=4, col=1\) is off the 4x5 map",
        ),
        (GRID, [(0, 0), (0, -1)], [(0, 1), (0, 3)], r"agent 1 start \(row=0, col=-1\) is off"),
        (GRID, [(0, 0)], [(2, 5)], r"agent 0 goal \(row=2, col=5\) is off the 4x5 map"),
        (
            GRID,
            [(0, 0), (0, 2)],
            [(0, 1), (0, 3)],
            r"agent 1 start \(row=0, col=2\) is on an obstacle",
        ),
        (
            GRID,
            [(0, 0), (0, 1)],
            [(0, 1), (3, 0)],
            r"agent 1 goal \(row=3, col=0\) is on an obstacle",
        ),
        (
            GRID,
            [(0, 0), (1, 1), (0, 0)],
            [(0, 1), (0, 3), (1, 0)],
            r"agents 0 and 2 share the start cell \(row=0, col=0\)",
        ),
        (
            GRID,
            [(0, 0), (1, 1), (2, 2)],
            [(0, 1), (3, 3), (3, 3)],
            r"agents 1 and 2 share the goal cell \(row=3, col=3\)",
        ),
        (GRID, [(0, 0), (1, 1)], [(0, 1)], "starts has 2 agents but goals has 1"),
        (GRID, [], [], "an instance needs at least one agent, got 0 starts"),
        (
            GRID,
            np.zeros((0, 2), dtype=np.int64),
            np.zeros((0, 2), dtype=np.int64),
            "needs at least one agent",
        ),
        (GRID, [0, 0], [0, 1], r"starts must have shape \[A, 2\] .*got \(2,\)"),
        (GRID, [(0.0, 0.0)], [(0, 1)], "starts must hold integer .* got dtype float64"),
        (GRID, [(0, 0)], [(0, 1, 2)], r"goals must have shape \[A, 2\]"),
        (GRID.astype(int), [(0, 0)], [(0, 1)], "grid must have dtype bool .* got int64"),
        (GRID[0], [(0, 0)], [(0, 1)], r"grid must be a 2-D bool array .* got shape \(5,\)"),
        (np.zeros((0, 3), dtype=bool), [(0, 0)], [(0, 1)], "grid must have at least one cell"),
    ],
)
def test_bad_instances_are_rejected(grid, starts, goals, message):
    with pytest.raises(InstanceError, match=message):
        Instance(grid, starts, goals)


def test_unreachable_goal_is_rejected():
    walled = GRID.copy()
    walled[2, 2] = walled[2, 3] = True  # seal the right-hand pocket (rows 0-1, cols 3-4)
    with pytest.raises(
        InstanceError,
        match=r"agent 1 goal \(row=0, col=4\) cannot be reached from its start \(row=3, col=1\)",
    ) as caught:
        Instance(walled, [(0, 0), (3, 1)], [(1, 1), (0, 4)])
    assert caught.value.agent == 1
    assert isinstance(caught.value, ValueError)


# -- MovingAI ------------------------------------------------------------------------------------


def write(path, text: str, newline: str = "\n"):
    path.write_bytes(text.replace("\n", newline).encode())
    return path


MAP_TEXT = "type octile\nheight 3\nwidth 4\nmap\n.G@T\nS..O\nW...\n"
SCEN_TEXT = (
    "version 1\n"
    "0\tm.map\t4\t3\t0\t0\t3\t2\t5.0\n"
    "1\tm.map\t4\t3\t1\t1\t0\t1\t3.4142\n"
    "\n"
    "2\tm.map\t4\t3\t2\t2\t1\t0\t2\n"
)


@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_read_movingai_characters_and_xy(tmp_path, newline):
    map_path = write(tmp_path / "m.map", MAP_TEXT, newline)
    scen_path = write(tmp_path / "m.scen", SCEN_TEXT, newline)
    inst = Instance.from_movingai(map_path, scen_path)
    np.testing.assert_array_equal(inst.grid, [[0, 0, 1, 1], [0, 0, 0, 1], [1, 0, 0, 0]])
    # x is the column, y the row.
    np.testing.assert_array_equal(inst.starts, [(0, 0), (1, 1), (2, 2)])
    np.testing.assert_array_equal(inst.goals, [(2, 3), (1, 0), (0, 1)])
    first_two = Instance.from_movingai(map_path, scen_path, num_agents=2)
    assert first_two.num_agents == 2
    np.testing.assert_array_equal(first_two.goals, inst.goals[:2])


def test_movingai_writer_format(tmp_path):
    small().to_movingai(tmp_path / "s.map", tmp_path / "s.scen")
    assert (tmp_path / "s.map").read_text() == (
        "type octile\nheight 4\nwidth 5\nmap\n..@..\n..@..\n....@\n@....\n"
    )
    lines = (tmp_path / "s.scen").read_text().splitlines()
    assert lines[0] == "version 1"
    # agent 0: (0, 0) -> (0, 4) detours below the wall: 4 + 2 * 2 = 8 moves.
    assert lines[1] == "0\ts.map\t5\t4\t0\t0\t4\t0\t8"
    for line, start, goal in zip(lines[1:], STARTS, GOALS, strict=True):
        assert int(line.split("\t")[-1]) == bfs_distance_map(GRID, start)[goal]


@given(random_instances())
def test_movingai_round_trip(tmp_path_factory, inst):
    folder = tmp_path_factory.mktemp("movingai")
    inst.to_movingai(folder / "a.map", folder / "a.scen")
    assert Instance.from_movingai(folder / "a.map", folder / "a.scen") == inst


def map_error(tmp_path, text: str) -> MapFormatError:
    path = write(tmp_path / "bad.map", text)
    with pytest.raises(MapFormatError) as caught:
        Instance.from_movingai(path, tmp_path / "unused.scen")
    assert str(caught.value).startswith(str(path) + ":")
    return caught.value


@pytest.mark.parametrize(
    ("text", "line", "column", "message"),
    [
        ("", 1, 1, "expected 'type <name>' on the first line, got ''"),
        ("typo octile\nheight 1\nwidth 1\nmap\n.\n", 1, 1, "expected 'type <name>'"),
        ("type octile\nheight x\nwidth 1\nmap\n.\n", 2, 1, "expected 'height <H>' or 'width <W>'"),
        ("type octile\nheight 1\nheight 1\nmap\n.\n", 3, 1, "must give both 'height' and 'width'"),
        ("type octile\nheight 0\nwidth 1\nmap\n", 2, 8, "height must be positive, got 0"),
        ("type octile\nheight 1\nwidth 1\nmapp\n.\n", 4, 1, "expected the line 'map', got 'mapp'"),
        (
            "type octile\nheight 2\nwidth 3\nmap\n...\n..\n",
            6,
            3,
            "map row 1 has 2 cells, expected width 3",
        ),
        ("type octile\nheight 2\nwidth 3\nmap\n...\n....\n", 6, 4, "map row 1 has 4 cells"),
        ("type octile\nheight 2\nwidth 3\nmap\n...\n.x.\n", 6, 2, "unknown map character 'x'"),
        ("type octile\nheight 3\nwidth 3\nmap\n...\n...\n", 7, 1, "expected 3 map rows, found 2"),
        (
            "type octile\nheight 1\nwidth 3\nmap\n...\n\n...\n",
            7,
            1,
            "unexpected text after the 1 map rows",
        ),
    ],
)
def test_malformed_maps(tmp_path, text, line, column, message):
    error = map_error(tmp_path, text)
    assert (error.line, error.column) == (line, column)
    assert message in str(error)
    assert str(error).startswith(f"{tmp_path / 'bad.map'}:{line}:{column}: ")


def test_map_width_and_height_order_is_free(tmp_path):
    path = write(tmp_path / "wh.map", "type octile\nwidth 3\nheight 1\nmap\n.@.\n")
    scen = write(tmp_path / "wh.scen", "version 1\n0\twh.map\t3\t1\t0\t0\t2\t0\t0\n")
    with pytest.raises(InstanceError, match=r"wh.scen:2: agent 0 goal \(row=0, col=2\) cannot"):
        Instance.from_movingai(path, scen)


SCEN_LINE = "0\tm.map\t4\t3\t0\t0\t3\t2\t5"


@pytest.mark.parametrize(
    ("text", "line", "column", "message"),
    [
        (
            "version 2\n" + SCEN_LINE + "\n",
            1,
            1,
            "expected 'version 1' on the first line, got 'version 2'",
        ),
        ("version 1\n0 m.map 4 3 0 0 3 2 5\n", 2, 1, "expected 9 tab-separated fields"),
        ("version 1\n" + SCEN_LINE + "\t7\n", 2, 1, "got 10"),
        (
            "version 1\n0\tm.map\t4\t3\tzero\t0\t3\t2\t5\n",
            2,
            13,
            "start_x must be an integer, got 'zero'",
        ),
        (
            "version 1\n0\tm.map\t4\t3\t0\t0\t3\t2.5\t5\n",
            2,
            19,
            "goal_y must be an integer, got '2.5'",
        ),
        ("version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\tfive\n", 2, 21, "optimal length must be a number"),
        ("version 1\nb\tm.map\t4\t3\t0\t0\t3\t2\t5\n", 2, 1, "bucket must be an integer"),
        (
            "version 1\n" + SCEN_LINE + "\n0\tm.map\t5\t3\t0\t0\t3\t2\t5\n",
            3,
            9,
            "map width 5 differs from the map file's width 4",
        ),
        (
            "version 1\n0\tm.map\t4\t30\t0\t0\t3\t2\t5\n",
            2,
            11,
            "map height 30 differs from the map file's height 3",
        ),
        (
            "version 1\n0\tm.map\t4\t3\t0\t0\t4\t2\t5\n",
            2,
            17,
            "goal_x=4 is outside the map (width 4)",
        ),
        (
            "version 1\n0\tm.map\t4\t3\t0\t-1\t3\t2\t5\n",
            2,
            15,
            "start_y=-1 is outside the map (height 3)",
        ),
    ],
)
def test_malformed_scenarios(tmp_path, text, line, column, message):
    map_path = write(tmp_path / "m.map", MAP_TEXT)
    scen_path = write(tmp_path / "bad.scen", text)
    with pytest.raises(MapFormatError) as caught:
        Instance.from_movingai(map_path, scen_path)
    assert (caught.value.line, caught.value.column) == (line, column)
    assert message in str(caught.value)
    assert str(caught.value).startswith(f"{scen_path}:{line}:{column}: ")


def test_scenario_agent_errors_name_the_line(tmp_path):
    map_path = write(tmp_path / "m.map", MAP_TEXT)
    on_wall = write(
        tmp_path / "wall.scen", "version 1\n" + SCEN_LINE + "\n\n0\tm.map\t4\t3\t2\t0\t1\t1\t1\n"
    )
    with pytest.raises(
        InstanceError,
        match=re.escape(f"{on_wall}:4: agent 1 start (row=0, col=2) is on an obstacle"),
    ):
        Instance.from_movingai(map_path, on_wall)
    twice = write(
        tmp_path / "twice.scen", "version 1\n" + SCEN_LINE + "\n0\tm.map\t4\t3\t1\t1\t3\t2\t1\n"
    )
    with pytest.raises(InstanceError, match=re.escape(f"{twice}:3: agents 0 and 1 share the goal")):
        Instance.from_movingai(map_path, twice)


def test_num_agents_errors(tmp_path):
    map_path = write(tmp_path / "m.map", MAP_TEXT)
    scen_path = write(tmp_path / "m.scen", SCEN_TEXT)
    with pytest.raises(ValueError, match=r"m.scen: num_agents=4 but the scenario has only 3 agent"):
        Instance.from_movingai(map_path, scen_path, num_agents=4)
    with pytest.raises(ValueError, match="num_agents must be a positive integer or None, got 0"):
        Instance.from_movingai(map_path, scen_path, num_agents=0)
    empty = write(tmp_path / "empty.scen", "version 1\n")
    with pytest.raises(InstanceError, match="at least one agent"):
        Instance.from_movingai(map_path, empty)


def test_non_utf8_map(tmp_path):
    path = tmp_path / "binary.map"
    path.write_bytes(b"type octile\n\xff\xfe")
    with pytest.raises(MapFormatError, match="binary.map: not a UTF-8 text file"):
        Instance.from_movingai(path, tmp_path / "x.scen")


# -- PRIMAL / PICO .npy --------------------------------------------------------------------------


def primal_state() -> np.ndarray:
    state = np.zeros((2, 4, 4))
    state[0, 0, 1] = -1
    state[0, 3, 3] = 1  # agent id 1 -> index 0
    state[0, 0, 0] = 2
    state[1, 2, 2] = 1
    state[1, 0, 0] = 2  # goal == start is allowed (PICO's sets contain such agents)
    return state


def test_primal_decoding(tmp_path):
    np.save(tmp_path / "env.npy", primal_state())
    inst = Instance.from_primal_npy(tmp_path / "env.npy")
    assert inst.grid.sum() == 1 and inst.grid[0, 1]
    np.testing.assert_array_equal(inst.starts, [(3, 3), (0, 0)])
    np.testing.assert_array_equal(inst.goals, [(2, 2), (0, 0)])
    np.save(tmp_path / "int.npy", primal_state().astype(np.int16))
    assert Instance.from_primal_npy(tmp_path / "int.npy") == inst


@given(random_instances())
def test_primal_round_trip(tmp_path_factory, inst):
    path = tmp_path_factory.mktemp("primal") / "env.npy"
    inst.to_primal_npy(path)
    saved = np.load(path)
    assert saved.dtype == np.float64 and saved.shape == (2, *inst.shape)
    assert Instance.from_primal_npy(path) == inst


def _with(**cells):
    def build():
        state = primal_state()
        for key, value in cells.items():
            layer, row, col = (int(v) for v in key[1:].split("_"))
            state[layer, row, col] = value
        return state

    return build


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: np.zeros((3, 4, 4)), r"expected an array of shape \[2, S, S\], got \(3, 4, 4\)"),
        (lambda: np.zeros((2, 4)), r"expected an array of shape \[2, S, S\]"),
        (lambda: primal_state().astype(str), "expected a numeric array"),
        (_with(c0_1_1=0.5), r"non-integer value 0.5 in layer 0 at \(row=1, col=1\)"),
        (_with(c1_1_1=np.nan), r"non-integer value nan in layer 1 at \(row=1, col=1\)"),
        (_with(c0_1_1=-2), r"unknown code -2 in layer 0 at \(row=1, col=1\)"),
        (_with(c1_3_0=-1), r"unknown code -1 in layer 1 at \(row=3, col=0\)"),
        (
            _with(c0_1_1=1),
            "agent id 1 \\(index 0\\) has 2 start cells in layer 0, expected exactly 1",
        ),
        (_with(c1_1_1=2), "agent id 2 \\(index 1\\) has 2 goal cells in layer 1"),
        (_with(c1_1_1=3), "agent id 3 \\(index 2\\) has 0 start cells in layer 0"),
        (_with(c0_1_1=3), "agent id 3 \\(index 2\\) has 0 goal cells in layer 1"),
        (lambda: np.zeros((2, 3, 3)), "no agents"),
    ],
)
def test_malformed_primal_files(tmp_path, build, message):
    path = tmp_path / "bad.npy"
    np.save(path, build())
    with pytest.raises(MapFormatError, match=message) as caught:
        Instance.from_primal_npy(path)
    assert str(caught.value).startswith(f"{path}: ")


def test_primal_goal_on_obstacle_names_the_file(tmp_path):
    path = tmp_path / "wall.npy"
    np.save(path, _with(c1_2_2=0, c1_0_1=1)())
    with pytest.raises(
        InstanceError, match=re.escape(f"{path}: agent 0 goal (row=0, col=1) is on")
    ):
        Instance.from_primal_npy(path)


def test_primal_not_an_array(tmp_path):
    path = write(tmp_path / "text.npy", "hello")
    with pytest.raises(MapFormatError, match="text.npy: not a .npy array file"):
        Instance.from_primal_npy(path)
    archive = tmp_path / "set.npz"
    np.savez(archive, instances=primal_state()[None])
    with pytest.raises(MapFormatError, match="expected a single .npy array"):
        Instance.from_primal_npy(archive)


def test_pico_set_file_errors(tmp_path):
    from cramp.instances import load_pico_set

    wrong_key = tmp_path / "wrong.npz"
    np.savez(wrong_key, envs=primal_state()[None])
    with pytest.raises(MapFormatError, match=r"no 'instances' array \(keys: \['envs'\]\)"):
        load_pico_set(wrong_key)
    flat = tmp_path / "flat.npz"
    np.savez(flat, instances=primal_state())
    with pytest.raises(MapFormatError, match=r"must have shape \[N, 2, S, S\], got \(2, 4, 4\)"):
        load_pico_set(flat)
    broken = tmp_path / "broken.npz"
    states = np.stack([primal_state(), _with(c1_1_1=3)()]).astype(np.int16)
    np.savez(broken, instances=states)
    with pytest.raises(MapFormatError, match=r"broken.npz: instance 1: agent id 3 \(index 2\)"):
        load_pico_set(broken)
    walled = tmp_path / "walled.npz"
    np.savez(walled, instances=np.stack([primal_state(), _with(c1_2_2=0, c1_0_1=1)()]))
    with pytest.raises(
        InstanceError, match=r"walled.npz: instance 1: agent 0 goal \(row=0, col=1\)"
    ):
        load_pico_set(walled)
    with pytest.raises(FileNotFoundError, match="no PICO set file 'nope'; shipped sets: 16_agents"):
        load_pico_set("nope")
    ok = tmp_path / "ok.npz"
    np.savez(ok, instances=np.stack([primal_state()] * 2).astype(np.int16))
    np.save(tmp_path / "one.npy", primal_state())
    assert load_pico_set(ok) == [Instance.from_primal_npy(tmp_path / "one.npy")] * 2


# -- random instances ----------------------------------------------------------------------------


@given(
    height=st.integers(2, 24),
    width=st.integers(2, 24),
    density=st.floats(0.0, 0.4),
    agent_share=st.floats(0.01, 0.5),
    seed=st.integers(0, 2**63 - 1),
)
def test_random_instance_invariants(height, width, density, agent_share, seed):
    num_cells = height * width
    num_agents = max(1, int(agent_share * (num_cells - round(density * num_cells))))
    try:
        inst = random_instance((height, width), density, num_agents, seed)
    except ValueError as error:
        # Only legitimate when the map really cannot hold the agents.
        assert "too few" in str(error) or "components of two or more cells" in str(error)
        return
    assert inst.shape == (height, width)
    assert inst.num_agents == num_agents
    assert int(inst.grid.sum()) == round(density * num_cells)
    # Everything the validating constructor checks (distinct, free, reachable) holds.
    assert Instance(inst.grid, inst.starts, inst.goals) == inst
    assert not (inst.starts == inst.goals).all(axis=1).any()
    labels = connected_components(inst.grid)
    sizes = np.bincount(labels[~inst.grid])
    assert (sizes[labels[inst.starts[:, 0], inst.starts[:, 1]]] >= 2).all()
    for array in (inst.grid, inst.starts, inst.goals):
        assert not array.flags.writeable


def test_random_instance_fills_a_whole_map():
    # Every free cell is a start and a goal: forces the goal-swap path of the generator.
    for seed in range(50):
        inst = random_instance(3, 0.0, 9, seed)
        assert Instance(inst.grid, inst.starts, inst.goals) == inst
        assert not (inst.starts == inst.goals).all(axis=1).any()
    two = random_instance((1, 2), 0.0, 2, 0)
    np.testing.assert_array_equal(two.goals, two.starts[::-1])


def test_random_instance_is_deterministic():
    assert random_instance(20, 0.3, 64, 7) == random_instance(20, 0.3, 64, 7)
    assert random_instance(20, 0.3, 64, 7) != random_instance(20, 0.3, 64, 8)
    first = np.random.default_rng(3)
    second = np.random.default_rng(3)
    draws_first = [random_instance((10, 12), 0.2, 8, first) for _ in range(3)]
    draws_second = [random_instance((10, 12), 0.2, 8, second) for _ in range(3)]
    assert draws_first == draws_second
    assert draws_first[0] != draws_first[1]  # the generator advances


def test_random_instance_density_is_exact():
    inst = random_instance(20, 0.3, 64, 0)
    assert int(inst.grid.sum()) == 120
    assert random_instance(20, 0.0, 8, 0).grid.sum() == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((4, 0.5, 9), "a 4x4 map at density 0.5 has 8 free cells, too few for 9 agents"),
        ((1, 0.0, 1), "a 1x1 map at density 0.0 has 1 free cells, too few for 1 agents"),
        ((3, 1.0, 1), "has 0 free cells"),
        ((0, 0.1, 1), "size must be positive, got height=0, width=0"),
        (("big", 0.1, 1), "size must be an int or a \\(height, width\\) pair, got 'big'"),
        ((5, 1.5, 1), "density must be in \\[0, 1\\], got 1.5"),
        ((5, 0.1, 0), "num_agents must be a positive integer, got 0"),
        ((5, 0.1, 2.5), "num_agents must be a positive integer, got 2.5"),
    ],
)
def test_random_instance_bad_arguments(args, message):
    with pytest.raises(ValueError, match=message):
        random_instance(*args, rng=0)


def test_random_instance_isolated_cells_only():
    # 10 obstacles in a 1x21 corridor leave 11 free cells; 11 agents need all of them in pockets
    # of two or more cells, which seed 0 misses in all 8 obstacle draws (deterministic).
    with pytest.raises(
        ValueError,
        match=r"a 1x21 map at density 0.476\d* \(10 obstacles\) left fewer than 11 cells in "
        r"components of two or more cells in 8 draws",
    ):
        random_instance((1, 21), 10 / 21, 11, 0)
