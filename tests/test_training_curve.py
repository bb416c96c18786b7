"""The held-out curve of a run (`cramp.training.curve`) from its metrics.csv."""

from __future__ import annotations

import csv

from PIL import Image

from cramp.training.curve import held_out_curve, main


def test_curve_reads_pretraining_and_rl_rows(tmp_path) -> None:
    rows = [
        {"iteration": 0, "wall_s": "", "pretrain/seconds": 60, "eval/success_rate": 0.25},
        {"iteration": 0, "wall_s": "", "pretrain/seconds": 120, "eval/success_rate": ""},
        {"iteration": 1, "wall_s": 30, "pretrain/seconds": "", "eval/success_rate": 0.5},
    ]
    with open(tmp_path / "metrics.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    assert held_out_curve(tmp_path) == [(1.0, 0.25), (2.5, 0.5)]
    out = tmp_path / "curve.png"
    assert main([f"{tmp_path}=run", "--out", str(out), "--reference", "shipped=0.69"]) == 0
    with Image.open(out) as image:
        assert image.format == "PNG"
    assert main([str(tmp_path / "missing"), "--out", str(out)]) == 2
