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


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_resume_from_an_older_checkpoint_drops_the_rows_past_it(tmp_path: Path) -> None:
    """A fallback resume (the newest checkpoint unreadable) continues from iteration 2 although
    rows 3-5 were written: they are dropped when row 3 is written again, not doubled."""
    columns = ["loss/total", "pretrain/round"]
    first = MetricsWriter(tmp_path, "x", tensorboard=False, use_csv=True, hparams={},
                          csv_columns=columns, append=False)
    for rnd in (0, 1):  # pretraining rows: iteration 0
        first.write({"iteration": 0, "frames": 0, "pretrain/round": rnd}, rnd)
    for it in range(1, 6):
        first.write({"iteration": it, "frames": 10 * it, "loss/total": float(it)}, 10 * it)
    first.close()
    resumed = MetricsWriter(tmp_path, "x", tensorboard=False, use_csv=True, hparams={},
                            csv_columns=columns, append=True)
    for it in (3, 4):
        resumed.write({"iteration": it, "frames": 10 * it, "loss/total": -float(it)}, 10 * it)
    resumed.close()
    rows = _rows(tmp_path / "metrics.csv")
    assert [(r["iteration"], r["pretrain/round"]) for r in rows] == [
        ("0", "0"), ("0", "1"), ("1", ""), ("2", ""), ("3", ""), ("4", "")]
    assert [r["loss/total"] for r in rows[2:]] == ["1.0", "2.0", "-3.0", "-4.0"]


def test_resumed_pretraining_drops_its_repeated_rounds(tmp_path: Path) -> None:
    columns = ["pretrain/round", "pretrain/updates"]
    first = MetricsWriter(tmp_path, "x", tensorboard=False, use_csv=True, hparams={},
                          csv_columns=columns, append=False)
    for rnd in range(4):
        first.write({"iteration": 0, "frames": 0, "pretrain/round": rnd,
                     "pretrain/updates": 10 * rnd}, 10 * rnd)
    first.write({"iteration": 1, "frames": 64}, 64)
    first.close()
    resumed = MetricsWriter(tmp_path, "x", tensorboard=False, use_csv=True, hparams={},
                            csv_columns=columns, append=True)
    resumed.write({"iteration": 0, "frames": 0, "pretrain/round": 2, "pretrain/updates": 23}, 23)
    resumed.close()
    rows = _rows(tmp_path / "metrics.csv")
    assert [(r["iteration"], r["pretrain/round"], r["pretrain/updates"]) for r in rows] == [
        ("0", "0", "0"), ("0", "1", "10"), ("0", "2", "23")]
