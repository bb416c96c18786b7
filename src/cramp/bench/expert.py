"""``python -m cramp.bench expert``: success rate, solve times and plan quality of the planners.

Two instance sources:

* default: for every (agents, density) ``--instances`` random square maps drawn with
  `cramp.instances.random_instance` (seeded, so every planner sees the same instances);
* ``--pico SETS``: the shipped PICO sets (comma-separated names such as
  ``64_agents_20_size_0.3_density``, or ``all-20`` for the sixteen 20x20 sets), the first
  ``--instances`` of each (default: all 100).

Every instance is solved by each planner under ``--time-limit``; returned plans are checked with
`cramp.validate`. The table reports the share solved, percentiles (p50 / p90 / p99 / max) of
the wall-clock time of every call (``all``: time-outs included, which shows how closely the
limit is kept), of the solved ones, and of the CPU time of every call (the process's own, with
`cramp.solve`'s validation for the planners run through it, or lacam3's as a child process; on
a machine shared with other jobs the wall clock runs faster than the planner's CPU), and the
sum of costs over its lower bound (the sum of the agents' BFS distances, summed over the
solved instances). With several planners a second table compares
the SoC ratio on the instances that all of them solved. ``--json`` keeps every outcome.

``--lacam3 PATH`` adds Okumura's lacam3 (github.com/Kei18/lacam3, built separately; its
``main`` binary) as planner ``lacam3``: each instance is written with `Instance.to_movingai` to a
temporary directory, solved by ``PATH -m MAP -i SCEN -N A -t SECONDS -o LOG`` and its plan read
back from the log and validated like ours. lacam3 takes whole seconds (``--time-limit`` must be
an integer then) and, by default, is anytime: it uses its whole limit.

``--lacam-options key=value,...`` passes options to `cramp.experts.lacam.plan` (for example
``refine_patience=None`` refines until the limit, ``refine=False`` returns LaCAM's first plan).
The kernels are compiled (`cramp.experts.warmup`) before anything is timed.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cramp.distances import bfs_distance_maps
from cramp.experts.validation import validate
from cramp.instances import load_pico_index, load_pico_set, random_instance
from cramp.planning import available_planners, planner_spec, solve


def _int_list(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def _float_list(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def _options(text: str) -> dict[str, Any]:
    """``key=value,...`` with Python literals as values (``None``, ``True``, numbers)."""
    options: dict[str, Any] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        key, sep, value = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"expected key=value, got {item!r}")
        try:
            options[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            options[key.strip()] = value.strip()
    return options


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m cramp.bench expert",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--planners",
        default=None,
        help="comma-separated planner names (default: odrmstar,lacam; with --pico: lacam)",
    )
    parser.add_argument("--agents", type=_int_list, default=[8, 16, 32])
    parser.add_argument("--densities", type=_float_list, default=[0.1, 0.2, 0.3])
    parser.add_argument(
        "--instances", type=int, default=None, help="instances per cell (default 20; PICO: 100)"
    )
    parser.add_argument("--size", type=int, default=20, help="map side length")
    parser.add_argument("--pico", default=None, help="PICO set names, comma-separated, or all-20")
    parser.add_argument("--time-limit", type=float, default=5.0, help="seconds per instance")
    parser.add_argument("--inflation", type=float, default=2.0, help="ODrM* inflation")
    parser.add_argument("--seed", type=int, default=0, help="seed of the instance generator")
    parser.add_argument("--lacam-options", type=_options, default={}, help="key=value,...")
    parser.add_argument("--lacam3", default=None, help="path of a lacam3 'main' binary")
    parser.add_argument("--output", default=None, help="also write the table to this file")
    parser.add_argument(
        "--json", default=None, help="also write every instance's outcome to this JSON file"
    )
    return parser


@dataclass
class _Cell:
    """One (planner, instance set) cell: per-instance outcomes, in instance order."""

    planner: str
    label: str
    times: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    solved: list[bool] = field(default_factory=list)
    costs: list[int | None] = field(default_factory=list)
    spans: list[int | None] = field(default_factory=list)
    bounds: list[int] = field(default_factory=list)


def _lower_bound(instance: Any) -> int:
    distances = bfs_distance_maps(np.asarray(instance.grid), np.asarray(instance.goals))
    starts = np.asarray(instance.starts)
    return int(distances[np.arange(len(starts)), starts[:, 0], starts[:, 1]].sum())


def _child_cpu_seconds() -> float:
    """CPU time of this process's finished children (lacam3 runs as a child)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return children.ru_utime + children.ru_stime


def _inflation_option(planner: str, args: argparse.Namespace) -> dict[str, Any]:
    """``--inflation`` for the planners whose registration accepts it (ODrM*), else nothing."""
    return {"inflation": args.inflation} if "inflation" in planner_spec(planner).options else {}


def _run_ours(planner: str, instance: Any, args: argparse.Namespace):
    """(wall seconds, CPU seconds, paths or None) of one planner call. LaCAM is called through
    `cramp.experts.lacam.plan` (with ``--lacam-options``) and the other planners through
    `cramp.solve`; the plans are validated outside the timed call (`cramp.solve` times its
    planner before validating, and that time is the one reported)."""
    if planner == "lacam":
        from cramp.experts.lacam import plan

        began, cpu = time.perf_counter(), time.process_time()
        paths, _ = plan(instance, time_limit=args.time_limit, **args.lacam_options)
        elapsed, cpu = time.perf_counter() - began, time.process_time() - cpu
        if paths is not None:
            validate(instance, paths, raise_on_error=True)
        return elapsed, cpu, paths
    options = _inflation_option(planner, args)
    cpu = time.process_time()
    solution = solve(instance, planner, time_limit=args.time_limit, **options)
    cpu = time.process_time() - cpu
    return solution.runtime_s, cpu, solution.paths if solution.success else None


def _read_lacam3_log(path: str) -> np.ndarray | None:
    """The plan of a lacam3 log (``solution=`` then ``t:(x,y),...`` lines) as [T+1, A, 2]."""
    with open(path, encoding="utf-8") as handle:
        lines = handle.read().splitlines()
    if "solved=1" not in lines or "solution=" not in lines:
        return None
    steps = []
    for line in lines[lines.index("solution=") + 1 :]:
        if ":" not in line:
            continue
        cells = line.split(":", 1)[1].strip().rstrip(",")
        pairs = [p.strip("()") for p in cells.split("),(")] if cells else []
        steps.append([[int(y), int(x)] for x, y in (p.split(",") for p in pairs)])
    return np.asarray(steps, dtype=np.int64) if steps else None


def _run_lacam3(binary: str, instance: Any, limit: int, workdir: str, tag: str):
    map_path = os.path.join(workdir, f"{tag}.map")
    scen_path = os.path.join(workdir, f"{tag}.scen")
    log_path = os.path.join(workdir, f"{tag}.log")
    instance.to_movingai(map_path, scen_path)
    command = [binary, "-m", map_path, "-i", scen_path, "-N", str(instance.num_agents)]
    command += ["-t", str(limit), "-o", log_path]
    began, cpu = time.perf_counter(), _child_cpu_seconds()
    subprocess.run(command, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    elapsed, cpu = time.perf_counter() - began, _child_cpu_seconds() - cpu
    paths = _read_lacam3_log(log_path) if os.path.exists(log_path) else None
    if paths is not None:
        validate(instance, paths, raise_on_error=True)
    return elapsed, cpu, paths


def _instance_sets(args: argparse.Namespace) -> list[tuple[str, list[Any]]]:
    if args.pico:
        if args.pico == "all-20":
            names = [e["file"].removesuffix(".npz") for e in load_pico_index() if e["size"] == 20]
        else:
            names = [n.strip() for n in args.pico.split(",") if n.strip()]
        count = args.instances
        return [(name, load_pico_set(name)[:count]) for name in names]
    sets = []
    for agents in args.agents:
        for density in args.densities:
            seed = args.seed * 1_000_003 + agents * 10_007 + int(density * 1000) * 101
            instances = [
                random_instance(args.size, density, agents, seed + index)
                for index in range(args.instances or 20)
            ]
            sets.append((f"{agents} agents, d {density:g}", instances))
    return sets


def _percentiles(values: list[float]) -> str:
    if not values:
        return "-"
    return " / ".join(f"{v:.3f}" for v in np.percentile(values, [50, 90, 99, 100]))


def _ratio(cell: _Cell, keep: list[bool]) -> str:
    cost = sum(c for c, k in zip(cell.costs, keep, strict=True) if k and c is not None)
    bound = sum(b for b, k in zip(cell.bounds, keep, strict=True) if k)
    return f"{cost / bound:.3f}" if bound else "-"


def run(args: argparse.Namespace, records: list[dict[str, Any]] | None = None) -> str:
    """Run the benchmark and return the markdown tables; with ``records`` (a list), append one
    dict per (planner, instance): planner, set, index, seconds, solved, soc, makespan, lb."""
    default = "lacam" if args.pico else "odrmstar,lacam"
    planners = [p.strip() for p in (args.planners or default).split(",") if p.strip()]
    unknown = [p for p in planners if p not in available_planners()]
    if unknown:
        raise SystemExit(f"--planners: unknown {unknown}; known: {available_planners()}")
    if (args.instances is not None and args.instances < 1) or args.time_limit <= 0:
        raise SystemExit("--instances must be >= 1 and --time-limit > 0")
    if args.lacam3 is not None:
        if not os.access(args.lacam3, os.X_OK):
            raise SystemExit(f"--lacam3: {args.lacam3!r} is not an executable")
        if float(args.time_limit) != int(args.time_limit):
            raise SystemExit("--lacam3 takes whole seconds: give an integer --time-limit")
        planners.append("lacam3")
    import cramp.experts

    cramp.experts.warmup()
    tiny = random_instance(6, 0.0, 2, 0)
    for name in planners:
        if name not in ("lacam", "lacam3"):
            options = _inflation_option(name, args)
            solve(tiny, name, time_limit=5.0, **options)
    source = (
        f"PICO sets, {args.instances or 100} instances each"
        if args.pico
        else f"Random {args.size}x{args.size} maps, {args.instances or 20} instances per cell, "
        f"seed {args.seed}"
    )
    lacam_options = ", ".join(f"{k}={v!r}" for k, v in args.lacam_options.items())
    lines = [
        f"{source}; time limit {args.time_limit:g} s; ODrM* inflation {args.inflation:g}; "
        f"lacam options: {lacam_options or 'defaults'}; "
        f"{platform.processor() or platform.machine()}, "
        f"{len(os.sched_getaffinity(0))} usable core(s), Python {platform.python_version()}.",
        "",
        "| planner | set | solved | all p50 / p90 / p99 / max s | solved p50 / p90 / p99 / "
        "max s | CPU p50 / p90 / p99 / max s | SoC / LB | mean SoC | mean makespan |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    comparison = []
    with tempfile.TemporaryDirectory(prefix="cramp-bench-") as workdir:
        for label, instances in _instance_sets(args):
            bounds = [_lower_bound(instance) for instance in instances]
            cells = []
            for planner in planners:
                cell = _Cell(planner, label, bounds=bounds)
                for index, instance in enumerate(instances):
                    if planner == "lacam3":
                        elapsed, cpu, paths = _run_lacam3(
                            args.lacam3, instance, int(args.time_limit), workdir, f"i{index}"
                        )
                    else:
                        elapsed, cpu, paths = _run_ours(planner, instance, args)
                    cell.times.append(elapsed)
                    cell.cpu.append(cpu)
                    cell.solved.append(paths is not None)
                    metrics = _metrics(paths, instance)
                    cell.costs.append(metrics[0])
                    cell.spans.append(metrics[1])
                    if records is not None:
                        records.append(
                            {
                                "planner": planner,
                                "set": label,
                                "index": index,
                                "seconds": elapsed,
                                "cpu_seconds": cpu,
                                "solved": paths is not None,
                                "soc": metrics[0],
                                "makespan": metrics[1],
                                "lb": bounds[index],
                            }
                        )
                cells.append(cell)
                lines.append(_row(cell))
                print(lines[-1], file=sys.stderr, flush=True)
            if len(cells) > 1:
                both = [all(c.solved[k] for c in cells) for k in range(len(instances))]
                ratios = ", ".join(f"{c.planner} {_ratio(c, both)}" for c in cells)
                comparison.append(f"| {label} | {sum(both)}/{len(instances)} | {ratios} |")
    if comparison:
        lines += ["", "| set | solved by all | SoC / LB on those |", "|---|---|---|", *comparison]
    return "\n".join(lines) + "\n"


def _metrics(paths: np.ndarray | None, instance: Any) -> tuple[int | None, int | None]:
    if paths is None:
        return None, None
    from cramp.experts.solution import path_metrics

    metrics = path_metrics(paths, np.asarray(instance.goals))
    return metrics["sum_of_costs"], metrics["makespan"]


def _row(cell: _Cell) -> str:
    solved = sum(cell.solved)
    total = len(cell.solved)
    solved_times = [t for t, s in zip(cell.times, cell.solved, strict=True) if s]
    costs = [c for c in cell.costs if c is not None]
    spans = [m for m in cell.spans if m is not None]
    return (
        f"| {cell.planner} | {cell.label} | {solved}/{total} ({100 * solved / total:.0f} %) | "
        f"{_percentiles(cell.times)} | {_percentiles(solved_times)} | {_percentiles(cell.cpu)} | "
        f"{_ratio(cell, cell.solved)} | {np.mean(costs) if costs else float('nan'):.1f} | "
        f"{np.mean(spans) if spans else float('nan'):.1f} |"
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    records: list[dict[str, Any]] = []
    table = run(args, records)
    print(table)
    if args.output:
        with open(args.output, "w", encoding="utf-8") as handle:
            handle.write(table)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(records, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
