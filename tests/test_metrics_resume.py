"""A run resumed by a version that logs other metrics keeps one consistent ``metrics.csv``."""

from __future__ import annotations

import csv
from pathlib import Path

from cramp.training.metrics import MetricsWriter


def test_resumed_run_with_new_columns_rewrites_the_header(tmp_path: Path) -> None:
    old = MetricsWriter(tmp_path, "x", tensorboard=False, use_csv=True, hparams={},
                        csv_columns=["loss/total", "reward/crowd"], append=False)
    old.write({"iteration": 1, "frames": 10, "loss/total": 0.5, "reward/crowd": 0.0}, 10)
    old.close()
    new = MetricsWriter(tmp_path, "x", tensorboard=False, use_csv=True, hparams={},
                        csv_columns=["loss/total", "reward/crowd", "reward/blocking"],
                        append=True)
    new.write({"iteration": 2, "frames": 20, "loss/total": 0.25, "reward/crowd": 0.0,
               "reward/blocking": -0.1}, 20)
    new.close()
    with open(tmp_path / "metrics.csv", newline="") as handle:
        reader = csv.DictReader(handle)
        rows = list(reader)
        assert reader.fieldnames[-1] == "reward/blocking"
    assert [row["iteration"] for row in rows] == ["1", "2"]
    assert rows[0]["loss/total"] == "0.5" and rows[0]["reward/blocking"] == ""
    assert rows[1]["reward/blocking"] == "-0.1"
    # The same columns again: the file is appended to, not rewritten.
    before = (tmp_path / "metrics.csv").stat().st_ino
    again = MetricsWriter(tmp_path, "x", tensorboard=False, use_csv=True, hparams={},
                          csv_columns=["loss/total", "reward/crowd", "reward/blocking"],
                          append=True)
    again.close()
    assert (tmp_path / "metrics.csv").stat().st_ino == before
