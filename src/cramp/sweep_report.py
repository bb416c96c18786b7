"""``python -m cramp.sweep_report <multirun dir>``: one table row per sweep job (docs/sweeps.md).

A job is any folder under the multirun directory that holds ``.hydra/overrides.yaml``. Its row
lists its overrides and its final metrics. The overrides come from that file, without the keys
its Hydra config excludes from directory names (``resume`` and the like). For each column, the
final metric is the last value that the job wrote to ``metrics.csv``; metrics such as
``eval/*`` are written only on some iterations, so this is their latest value. A job without a
``metrics.csv`` is read from its tensorboard events instead.

Outputs, in ``--out`` (default: the multirun directory):

- ``sweep_report.md``: a markdown table of the metrics chosen with ``--metrics``; it is also
  printed.
- ``sweep_report.csv``: every override and every final metric.
- ``sweep_report_tensorboard/``: one tensorboard hparams entry per job (open it with
  ``tensorboard --logdir <out>/sweep_report_tensorboard``, tab HPARAMS).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = ["DEFAULT_METRICS", "JobResult", "collect_jobs", "main", "markdown_table", "write_report"]

DEFAULT_METRICS = (
    "iteration", "frames", "wall_s", "episode/return", "episode/success_rate",
    "eval/success_rate", "curriculum/level", "curriculum/boosted_success", "loss/total",
)  # fmt: skip
"""Columns of the markdown table (those that some job has), unless ``--metrics`` says others."""

REPORT_TB_DIR = "sweep_report_tensorboard"


@dataclass
class JobResult:
    """One sweep job: its folder (relative to the multirun dir), overrides, final metrics."""

    name: str
    path: Path
    overrides: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    source: str = "none"


def _excluded_keys(job_dir: Path) -> set[str]:
    hydra_file = job_dir / ".hydra" / "hydra.yaml"
    if not hydra_file.is_file():
        return set()
    tree = yaml.safe_load(hydra_file.read_text()) or {}
    node = tree.get("hydra", {}).get("job", {}).get("config", {}).get("override_dirname", {})
    return set(node.get("exclude_keys") or [])


def read_overrides(job_dir: Path) -> dict[str, str]:
    """``key -> value`` of the job's task overrides (``+``/``~`` prefixes dropped), without
    the keys excluded from run-directory names."""
    path = job_dir / ".hydra" / "overrides.yaml"
    entries = yaml.safe_load(path.read_text()) or []
    if not isinstance(entries, list):
        raise ValueError(f"{path}: expected a list of overrides, got {type(entries).__name__}")
    excluded = _excluded_keys(job_dir)
    out: dict[str, str] = {}
    for entry in entries:
        key, sep, value = str(entry).partition("=")
        if not sep:
            raise ValueError(f"{path}: override {entry!r} has no '='")
        key = key.lstrip("+~")
        if key not in excluded:
            out[key] = value
    return out


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def read_csv_metrics(path: Path) -> dict[str, float]:
    """The last numeric value of every column of a ``metrics.csv``."""
    final: dict[str, float] = {}
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            for key, text in row.items():
                if key is None or text in (None, ""):
                    continue
                value = _number(text)
                if value is not None:
                    final[key] = value
    return final


def read_tensorboard_metrics(job_dir: Path) -> dict[str, float]:
    """The last value of every scalar tag in the job's tensorboard event files."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    final: dict[str, tuple[int, float]] = {}
    for events in sorted(job_dir.rglob("events.out.tfevents.*")):
        accumulator = EventAccumulator(str(events), size_guidance={"scalars": 0})
        accumulator.Reload()
        for tag in accumulator.Tags().get("scalars", []):
            scalars = accumulator.Scalars(tag)
            if scalars and (tag not in final or scalars[-1].step >= final[tag][0]):
                final[tag] = (scalars[-1].step, float(scalars[-1].value))
    return {tag: value for tag, (_, value) in final.items()}


def collect_jobs(multirun_dir: str | Path) -> list[JobResult]:
    """Every job under ``multirun_dir``, sorted by folder name."""
    root = Path(multirun_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such multirun directory")
    jobs = []
    for overrides_file in sorted(root.rglob(".hydra/overrides.yaml")):
        job_dir = overrides_file.parent.parent
        if ".submitit" in job_dir.relative_to(root).parts:
            continue
        job = JobResult(name=str(job_dir.relative_to(root)), path=job_dir,
                        overrides=read_overrides(job_dir))  # fmt: skip
        metrics_csv = job_dir / "metrics.csv"
        if metrics_csv.is_file():
            job.metrics, job.source = read_csv_metrics(metrics_csv), "metrics.csv"
        elif any(job_dir.rglob("events.out.tfevents.*")):
            job.metrics, job.source = read_tensorboard_metrics(job_dir), "tensorboard"
        jobs.append(job)
    return jobs


def _format(value: Any) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return f"{value:.4g}"
    return str(value)


def markdown_table(jobs: Sequence[JobResult], metrics: Sequence[str]) -> str:
    """Markdown table: job, one column per override key, then the given metrics."""
    keys = sorted({k for job in jobs for k in job.overrides})
    header = ["job", *keys, *metrics]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for job in jobs:
        cells = [job.name, *(job.overrides.get(k, "") for k in keys)]
        cells += [_format(job.metrics[m]) if m in job.metrics else "-" for m in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _hparam_value(text: str) -> float | str | bool:
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(value, (bool, int, float)):
        return float(value) if not isinstance(value, bool) else value
    return text


def write_tensorboard_hparams(jobs: Sequence[JobResult], out_dir: Path) -> Path:
    """One hparams entry per job (its overrides vs. its finite final metrics)."""
    from torch.utils.tensorboard import SummaryWriter

    log_dir = out_dir / REPORT_TB_DIR
    log_dir.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for job in jobs for k in job.overrides})
    for job in jobs:
        hparams = {k: _hparam_value(job.overrides[k]) if k in job.overrides else "" for k in keys}
        metrics = {
            f"final/{k}": v for k, v in job.metrics.items() if isinstance(v, float)
            and math.isfinite(v)
        }
        with SummaryWriter(log_dir=str(log_dir)) as writer:
            writer.add_hparams(hparams or {"job": job.name}, metrics, run_name=job.name)
    return log_dir


def write_report(
    jobs: Sequence[JobResult], out_dir: str | Path, metrics: Sequence[str] | None = None,
    tensorboard: bool = True,
) -> str:
    """Write ``sweep_report.md``, ``sweep_report.csv`` and the hparams events; return the
    markdown table."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if metrics is None:
        present = {k for job in jobs for k in job.metrics}
        metrics = [m for m in DEFAULT_METRICS if m in present]
    table = markdown_table(jobs, metrics)
    (out / "sweep_report.md").write_text(table)
    keys = sorted({k for job in jobs for k in job.overrides})
    metric_names = sorted({k for job in jobs for k in job.metrics})
    with open(out / "sweep_report.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["job", *keys, *metric_names, "metrics_source"])
        for job in jobs:
            writer.writerow([
                job.name, *(job.overrides.get(k, "") for k in keys),
                *(repr(job.metrics[m]) if m in job.metrics else "" for m in metric_names),
                job.source,
            ])
    if tensorboard and jobs:
        write_tensorboard_hparams(jobs, out)
    return table


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m cramp.sweep_report",
        description="Table of a Hydra multirun's jobs: overrides and final metrics.",
    )
    parser.add_argument("multirun_dir", type=Path, help="the sweep directory (hydra.sweep.dir)")
    parser.add_argument("--out", type=Path, default=None,
                        help="where the report files go (default: the multirun directory)")
    parser.add_argument("--metrics", default=None,
                        help="comma-separated metric names for the markdown table")
    parser.add_argument("--no-tensorboard", action="store_true",
                        help="skip the tensorboard hparams view")
    args = parser.parse_args(argv)
    try:
        jobs = collect_jobs(args.multirun_dir)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not jobs:
        print(f"error: no sweep jobs (.hydra/overrides.yaml) under {args.multirun_dir}",
              file=sys.stderr)  # fmt: skip
        return 2
    metrics = [m.strip() for m in args.metrics.split(",") if m.strip()] if args.metrics else None
    out = args.out if args.out is not None else args.multirun_dir
    table = write_report(jobs, out, metrics, tensorboard=not args.no_tensorboard)
    print(table, end="")
    print(f"\n{len(jobs)} job(s); wrote {out / 'sweep_report.md'}, {out / 'sweep_report.csv'}"
          + ("" if args.no_tensorboard else f", {out / REPORT_TB_DIR}/"))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
