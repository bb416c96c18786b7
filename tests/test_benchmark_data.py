"""The shipped benchmark sets load completely and hold what their READMEs say."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from cramp.instances import (
    POGEMA_AGENT_COUNTS,
    Instance,
    benchmark_dir,
    load_pico_index,
    load_pico_set,
    load_pogema_random,
)


def check_agents_on_free_cells(inst: Instance) -> None:
    # Independent of Instance's own validation: one start and one goal per agent, all free.
    assert inst.starts.shape == inst.goals.shape == (inst.num_agents, 2)
    assert not inst.grid[inst.starts[:, 0], inst.starts[:, 1]].any()
    assert not inst.grid[inst.goals[:, 0], inst.goals[:, 1]].any()
    assert len({tuple(cell) for cell in inst.starts.tolist()}) == inst.num_agents
    assert len({tuple(cell) for cell in inst.goals.tolist()}) == inst.num_agents


def test_benchmark_dir_holds_the_data():
    root = benchmark_dir()
    assert (root / "README.md").is_file()
    assert (root / "paper-table1.csv").is_file()
    assert (root / "pogema-random" / "published-results.csv").is_file()


def test_all_pico_sets_load():
    index = load_pico_index()
    assert len(index) == 31
    total = 0
    for entry in index:
        instances = load_pico_set(benchmark_dir() / "pico" / entry["file"])
        assert len(instances) == entry["instances"] == 100
        raw = np.load(benchmark_dir() / "pico" / entry["file"])["instances"]
        for inst, state in zip(instances, raw, strict=True):
            assert inst.shape == (entry["size"], entry["size"])
            assert inst.num_agents == entry["agents"]
            check_agents_on_free_cells(inst)
            # One start cell and one goal cell per agent id in the raw arrays.
            ids = np.arange(1, entry["agents"] + 1)
            np.testing.assert_array_equal(np.bincount(state[0][state[0] > 0]), [0, *[1] * len(ids)])
            np.testing.assert_array_equal(np.bincount(state[1][state[1] > 0]), [0, *[1] * len(ids)])
        obstacle_fraction = np.mean([inst.obstacle_density for inst in instances])
        assert obstacle_fraction == pytest.approx(entry["obstacle_fraction"], abs=1e-4)
        total += len(instances)
    assert total == 3100


def test_pico_set_by_name():
    by_name = load_pico_set("8_agents_20_size_0.1_density")
    assert by_name == load_pico_set("8_agents_20_size_0.1_density.npz")
    assert by_name == load_pico_set(benchmark_dir() / "pico" / "8_agents_20_size_0.1_density.npz")


@pytest.mark.parametrize(
    "name",
    [
        "8_agents_20_size_0.1_density",
        "8_agents_20_size_0.3_density",
        "64_agents_20_size_0.1_density",
        "64_agents_20_size_0.3_density",
    ],
)
def test_raw_examples_equal_set_entry_zero(name):
    raw_path = benchmark_dir() / "pico" / "raw-examples" / f"{name}_id_0_environment.npy"
    raw = Instance.from_primal_npy(raw_path)
    assert raw == load_pico_set(name)[0]
    np.testing.assert_array_equal(
        np.load(raw_path), np.load(benchmark_dir() / "pico" / f"{name}.npz")["instances"][0]
    )


def test_all_pogema_random_instances_load():
    instances = load_pogema_random()
    assert len(instances) == 768
    counts = {count: 0 for count in POGEMA_AGENT_COUNTS}
    for map_name, count, inst in instances:
        assert map_name.startswith("validation-random-seed-")
        assert inst.num_agents == count
        assert 17 <= inst.height <= 21 and 17 <= inst.width <= 21
        assert 0.09 <= inst.obstacle_density <= 0.31
        check_agents_on_free_cells(inst)
        # POGEMA's generator never puts a goal on any start.
        starts = {tuple(cell) for cell in inst.starts.tolist()}
        assert not starts & {tuple(cell) for cell in inst.goals.tolist()}
        counts[count] += 1
    assert counts == {count: 128 for count in POGEMA_AGENT_COUNTS}
    # The six agent counts of a map share one grid.
    grids: dict[str, np.ndarray] = {}
    for name, _, inst in instances:
        np.testing.assert_array_equal(grids.setdefault(name, inst.grid), inst.grid)
    assert len(grids) == 128


def test_pogema_filter_and_results_cover_the_maps():
    sixteen = load_pogema_random(16)
    assert len(sixteen) == 128 and {count for _, count, _ in sixteen} == {16}
    with pytest.raises(ValueError, match=r"num_agents must be None or one of \(8, 16, 24, 32, 48"):
        load_pogema_random(10)
    with open(benchmark_dir() / "pogema-random" / "published-results.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows
    instance_keys = {(name, count) for name, count, _ in load_pogema_random()}
    assert {(row["map"], int(row["agents"])) for row in rows} == instance_keys
