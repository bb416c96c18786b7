"""``python -m cramp.bench expert`` with PICO sets, LaCAM options and lacam3 logs."""

from __future__ import annotations

import json
import stat

import numpy as np

from cramp.bench import expert

_LOG = """agents=2
map_file=x.map
solver=planner
solved=1
soc=3
comp_time=1
starts=(0,0),(2,1),
goals=(1,0),(2,2),
solution=
0:(0,0),(2,1),
1:(1,0),(2,2),
"""


def test_lacam3_log_is_read_as_row_col_paths(tmp_path) -> None:
    path = tmp_path / "log.txt"
    path.write_text(_LOG)
    paths = expert._read_lacam3_log(str(path))
    np.testing.assert_array_equal(paths, [[[0, 0], [1, 2]], [[0, 1], [2, 2]]])
    path.write_text(_LOG.replace("solved=1", "solved=0"))
    assert expert._read_lacam3_log(str(path)) is None


def test_pico_run_writes_tables_and_records(tmp_path) -> None:
    output = tmp_path / "table.md"
    records = tmp_path / "records.json"
    code = expert.main(
        [
            "--pico", "8_agents_20_size_0.3_density,16_agents_20_size_0.3_density",
            "--instances", "2", "--time-limit", "1",
            "--lacam-options", "refine_patience=None,neighborhood=2",
            "--output", str(output), "--json", str(records),
        ]
    )
    assert code == 0
    table = output.read_text()
    assert "| lacam | 8_agents_20_size_0.3_density | 2/2 (100 %) |" in table
    assert "refine_patience=None" in table
    rows = json.loads(records.read_text())
    assert len(rows) == 4
    assert all(row["solved"] and row["soc"] >= row["lb"] for row in rows)
    assert all(row["seconds"] <= 1.1 + 0.1 for row in rows)


def test_lacam3_binary_runs_on_the_same_instances(tmp_path) -> None:
    # A stand-in for lacam3's main that takes its arguments and reports a failure in its log.
    fake = tmp_path / "fake_lacam3"
    fake.write_text(
        "#!/bin/sh\n"
        "while [ $# -gt 0 ]; do case $1 in -o) out=$2; shift;; esac; shift; done\n"
        "echo solved=0 > \"$out\"\n"
    )
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    records = tmp_path / "records.json"
    expert.main(
        [
            "--pico", "8_agents_20_size_0_density", "--instances", "1", "--time-limit", "1",
            "--lacam3", str(fake), "--json", str(records),
        ]
    )
    rows = json.loads(records.read_text())
    assert [row["planner"] for row in rows] == ["lacam", "lacam3"]
    assert rows[0]["solved"] and not rows[1]["solved"]
    assert rows[0]["lb"] == rows[1]["lb"] > 0
