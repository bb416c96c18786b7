"""``python -m cramp.bench expert``: success rate and solve times of the centralised planners.

For every (planner, agents, density) it draws ``--instances`` random square maps with
`cramp.instances.random_instance` (seeded, so every planner sees the same instances), solves
each with `cramp.solve` under ``--time-limit`` and reports the success rate and the p50 / p90 /
max wall-clock solve time over all instances (time-outs count at their full time). The output
is a markdown table, optionally written to ``--output``.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time

import numpy as np

from cramp.instances import random_instance
from cramp.planning import available_planners, solve


def _int_list(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def _float_list(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m cramp.bench expert", description=__doc__)
    parser.add_argument(
        "--planners",
        default="odrmstar,lacam",
        help="comma-separated planner names (default: odrmstar,lacam)",
    )
    parser.add_argument("--agents", type=_int_list, default=[8, 16, 32])
    parser.add_argument("--densities", type=_float_list, default=[0.1, 0.2, 0.3])
    parser.add_argument("--instances", type=int, default=20, help="instances per cell")
    parser.add_argument("--size", type=int, default=20, help="map side length")
    parser.add_argument("--time-limit", type=float, default=5.0, help="seconds per instance")
    parser.add_argument("--inflation", type=float, default=2.0, help="ODrM* inflation")
    parser.add_argument("--seed", type=int, default=0, help="seed of the instance generator")
    parser.add_argument("--output", default=None, help="also write the table to this file")
    return parser


def _warm_up(planners: list[str], inflation: float) -> None:
    """Compile numba kernels before timing (a tiny instance per planner)."""
    instance = random_instance(6, 0.0, 2, 0)
    for name in planners:
        options = {"inflation": inflation} if name == "odrmstar" else {}
        solve(instance, name, time_limit=5.0, **options)


def run(args: argparse.Namespace) -> str:
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    unknown = [p for p in planners if p not in available_planners()]
    if unknown:
        raise SystemExit(f"--planners: unknown {unknown}; known: {available_planners()}")
    if args.instances < 1 or args.time_limit <= 0:
        raise SystemExit("--instances must be >= 1 and --time-limit > 0")
    _warm_up(planners, args.inflation)
    lines = [
        f"Random {args.size}x{args.size} maps, {args.instances} instances per cell, "
        f"time limit {args.time_limit:g} s, ODrM* inflation {args.inflation:g}, "
        f"seed {args.seed}; {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}.",
        "",
        "| planner | agents | density | solved | p50 s | p90 s | max s | mean SoC "
        "| mean makespan |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for planner in planners:
        options = {"inflation": args.inflation} if planner == "odrmstar" else {}
        for agents in args.agents:
            for density in args.densities:
                times, costs, spans, solved = [], [], [], 0
                for index in range(args.instances):
                    seed = args.seed * 1_000_003 + agents * 10_007 + int(density * 1000) * 101
                    instance = random_instance(args.size, density, agents, seed + index)
                    began = time.perf_counter()
                    solution = solve(instance, planner, time_limit=args.time_limit, **options)
                    times.append(time.perf_counter() - began)
                    if solution.success:
                        solved += 1
                        costs.append(solution.sum_of_costs)
                        spans.append(solution.makespan)
                p50, p90 = np.percentile(times, [50, 90])
                soc = f"{np.mean(costs):.1f}" if costs else "-"
                span = f"{np.mean(spans):.1f}" if spans else "-"
                lines.append(
                    f"| {planner} | {agents} | {density:g} | {solved}/{args.instances} "
                    f"({100 * solved / args.instances:.0f} %) | {p50:.3f} | {p90:.3f} | "
                    f"{max(times):.3f} | {soc} | {span} |"
                )
                print(lines[-1], file=sys.stderr, flush=True)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    table = run(args)
    print(table)
    if args.output:
        with open(args.output, "w", encoding="utf-8") as handle:
            handle.write(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
