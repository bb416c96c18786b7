"""``python -m cramp.training.curve RUN_DIR [RUN_DIR ...] --out curve.png``: the held-out
success of one or more runs against wall time, read from their ``metrics.csv``.

Pretraining rows (iteration 0) are placed at ``pretrain/seconds``; RL rows at ``wall_s`` plus
the pretraining time. Rows without a held-out evaluation are skipped.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no window
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["held_out_curve", "main"]


def _number(text: str | None) -> float:
    try:
        return float(text) if text is not None and text != "" else math.nan
    except ValueError:
        return math.nan


def held_out_curve(run_dir: str | Path) -> list[tuple[float, float]]:
    """``(minutes, held-out success rate)`` of every evaluated row of ``run_dir/metrics.csv``."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics.csv (is {run_dir} a training run dir?)")
    points = []
    pretrain_s = 0.0
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            success = _number(row.get("eval/success_rate"))
            seconds = _number(row.get("pretrain/seconds"))
            if not math.isnan(seconds):
                pretrain_s = seconds
                at = seconds
            else:
                at = pretrain_s + _number(row.get("wall_s"))
            if not math.isnan(success) and not math.isnan(at):
                points.append((at / 60.0, success))
    return points


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cramp.training.curve", description=__doc__)
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR[=LABEL]")
    parser.add_argument("--out", required=True, metavar="FILE.png")
    parser.add_argument("--title", default="held-out success against wall time")
    parser.add_argument("--reference", action="append", default=[], metavar="LABEL=VALUE",
                        help="a horizontal line, e.g. 'shipped policy=0.69'")
    args = parser.parse_args(argv)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    try:
        for spec in args.runs:
            folder, _, label = spec.partition("=")
            points = held_out_curve(folder)
            if not points:
                raise ValueError(f"{folder}: no held-out evaluation rows in metrics.csv")
            ax.plot([p[0] for p in points], [p[1] for p in points], marker="o",
                    label=label or Path(folder).name)
        for spec in args.reference:
            label, _, value = spec.rpartition("=")
            ax.axhline(float(value), linestyle="--", color="grey", linewidth=1)
            ax.annotate(label, (0, float(value)), textcoords="offset points", xytext=(4, 4),
                        fontsize=8, color="grey")
    except (FileNotFoundError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    ax.set_xlabel("wall time (minutes)")
    ax.set_ylabel("held-out success rate")
    ax.set_ylim(0, 1)
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
