"""The held-out validation set that decides whether new weights replace the shipped ones.

Never the benchmark sets (they are for evaluation only): fresh random 20x20 instances from
:func:`cramp.instances.random_instance` with one fixed seed, 16 per cell for 8 / 16 / 32
agents at obstacle densities 0.1 / 0.2 / 0.3 (the Table I region where policies differ), then
64 agents at densities 0 / 0.1 / 0.2 (Table I's large-team row, where step 5 regressed unseen;
drawn after the first nine so those stay the instances earlier results used), under
the paper's protocol (priority collisions, 256 steps). ``--large-maps`` appends 40x40 and
80x80 cells at density 0.3 (32 and 64 agents; 256 and 384 steps) for weights trained on larger
maps, drawn after the twelve so those stay the same. Weights are compared by the number of
solved instances under the execution they will be shipped with::

    python -m cramp.evaluation.validation shipped runs/learner5 --execution sample

A margin of a few instances is within the noise of 16-instance cells. ``--draw k`` (k >= 1)
plays a further, independent draw of the same cells (seed ``VALIDATION_SEED + k``; draw 0 is
the standard set), and ``--per-cell`` sets how many instances each cell holds, so a margin
seen on the standard set can be confirmed on instances that did not select it (with k >= 1:
draw 0 with more instances per cell starts with the standard ones). ``--shield pibt_swap``
runs the shielded rows (``--execution shield``) with PIBT's swap technique.

prints one row per checkpoint and execution: success % per cell and the total. Exit status: 0
done; 2 a user error (a checkpoint that cannot be loaded, a bad argument), every problem on
its own line, before any instance is played, without a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
import torch

from cramp.evaluation.checkpoint_policy import load_checkpoint_provider
from cramp.evaluation.metrics import aggregate
from cramp.evaluation.policies import run_policy_on_set
from cramp.evaluation.protocol import InstanceSet
from cramp.instances import random_instance
from cramp.policy import MASKS, SHIELDS, CheckpointError, Execution

__all__ = ["VALIDATION_SEED", "ValidationRow", "draw_seed", "main", "validation_sets",
           "validate_checkpoint"]

VALIDATION_SEED = 20261217
TEAMS = (8, 16, 32)
DENSITIES = (0.1, 0.2, 0.3)
# Cells drawn after the TEAMS x DENSITIES grid (appended, so the first nine are unchanged).
LARGE_TEAM_CELLS = ((64, 0.0), (64, 0.1), (64, 0.2))
# With large_maps=True (``--large-maps``), drawn after all of the above: (size, density, agents,
# step cap), the caps of the `large` suite's protocol (256 on 40x40, 384 on 80x80).
LARGE_MAP_CELLS = ((40, 0.3, 32, 256), (40, 0.3, 64, 256), (80, 0.3, 64, 384))
PER_CELL = 16
SIZE = 20
MAX_STEPS = 256


def draw_seed(draw: int) -> int:
    """Seed of validation draw ``draw`` (0: the standard set; k >= 1: further independent
    draws of the same cells, for confirming a margin on instances that did not select it)."""
    if isinstance(draw, bool) or not isinstance(draw, (int, np.integer)) or draw < 0:
        raise ValueError(f"a validation draw is an int >= 0, got {draw!r}")
    return VALIDATION_SEED + int(draw)


def validation_sets(seed: int = VALIDATION_SEED, per_cell: int = PER_CELL,
                    large_maps: bool = False) -> list[InstanceSet]:
    """The twelve cells, drawn from one generator in a fixed order (teams outer, densities
    inner, then ``LARGE_TEAM_CELLS``), so the set is the same on every machine and in every
    run; with ``large_maps`` the three ``LARGE_MAP_CELLS`` follow (the twelve unchanged)."""
    rng = np.random.default_rng(seed)
    out = []
    cells = [(SIZE, d, a, MAX_STEPS) for a in TEAMS for d in DENSITIES]
    cells += [(SIZE, d, a, MAX_STEPS) for a, d in LARGE_TEAM_CELLS]
    if large_maps:
        cells += list(LARGE_MAP_CELLS)
    for size, density, agents, max_steps in cells:
        instances = [random_instance(size, density, agents, rng) for _ in range(per_cell)]
        name = f"{agents}a_d{density}" if size == SIZE else f"{size}x{size}_{agents}a_d{density}"
        out.append(InstanceSet(
            suite="validation", name=name, num_agents=agents, size=size,
            density=density, max_steps=max_steps, collision_system="priority",
            instances=instances,
        ))
    return out


@dataclass(frozen=True)
class ValidationRow:
    """One checkpoint under one execution: successes per cell (in `validation_sets` order)."""

    checkpoint: str
    execution: str
    successes: tuple[int, ...]
    per_cell: int
    seconds: float

    @property
    def total(self) -> int:
        return int(sum(self.successes))

    def line(self) -> str:
        cells = " ".join(f"{100 * s / self.per_cell:4.0f}" for s in self.successes)
        count = self.per_cell * len(self.successes)
        nine = len(TEAMS) * len(DENSITIES)
        first = (f" (first {nine} cells {sum(self.successes[:nine])}/{self.per_cell * nine})"
                 if len(self.successes) > nine else "")
        return (f"{self.checkpoint:32s} {self.execution:28s} {cells} | "
                f"{self.total}/{count}{first} ({self.seconds:.0f} s)")


def validate_checkpoint(checkpoint: str | None, execution: Execution,
                        sets: Sequence[InstanceSet]) -> ValidationRow:
    """Play every validation instance with ``checkpoint`` (None: the shipped policy)."""
    began = time.monotonic()
    provider = load_checkpoint_provider(checkpoint, execution=execution)
    successes = tuple(int(aggregate(run_policy_on_set(provider, s))["successes"]) for s in sets)
    return ValidationRow(checkpoint or "shipped", execution.label(), successes,
                         len(sets[0].instances), time.monotonic() - began)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line usage error (exit 2) instead of the usage block plus a line."""

    def error(self, message: str) -> NoReturn:
        usage = " ".join(self.format_usage().split())
        print(f"error: {message} ({usage})", file=sys.stderr)
        raise SystemExit(2)


def argument_problems(checkpoints: Sequence[str], threads: int,
                      guidance: float = 0.0) -> list[str]:
    """Every problem of the command line, one line each: checkpoints that cannot be loaded
    (each named, as `load_checkpoint_provider` reports it, including a ``guidance`` > 0 for a
    policy without cost-to-go channels) and a thread count below 1."""
    problems = []
    if threads < 1:
        problems.append(f"--threads must be >= 1, got {threads}")
    for name in dict.fromkeys(checkpoints):
        if name == "shipped" and not guidance:
            continue
        try:
            load_checkpoint_provider(None if name == "shipped" else name,
                                     execution=Execution(guidance=guidance))
        except (CheckpointError, ValueError, OSError) as error:
            problems.append(str(error).strip().splitlines()[0])
    return problems


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(
        prog="python -m cramp.evaluation.validation",
        description="Success of checkpoints on the held-out validation set (not a benchmark).")
    parser.add_argument("checkpoints", nargs="+",
                        help="checkpoint files or run dirs; 'shipped' for the shipped policy")
    parser.add_argument("--execution", action="append", choices=("greedy", "sample", "shield"),
                        help="decoding(s) to validate (repeatable; default: sample, the "
                             "shipped default)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--draw", type=int, default=0,
                        help="which draw of the cells (default 0, the standard set; k >= 1: an "
                             "independent draw with seed VALIDATION_SEED + k)")
    parser.add_argument("--per-cell", type=int, default=PER_CELL,
                        help=f"instances per cell (default {PER_CELL})")
    parser.add_argument("--large-maps", action="store_true",
                        help="append the 40x40 and 80x80 cells (LARGE_MAP_CELLS)")
    parser.add_argument("--mask", action="append", choices=MASKS,
                        help="action mask(s) of every execution (Execution.mask; repeatable; "
                             "default: valid)")
    parser.add_argument("--temperature", type=float, action="append",
                        help="sampling temperature(s) of the sampled executions (repeatable; "
                             "default 1)")
    parser.add_argument("--shield", action="append",
                        choices=[name for name in SHIELDS if name != "none"],
                        help="shield(s) of --execution shield (repeatable; default: pibt)")
    parser.add_argument("--guidance", type=float, action="append",
                        help="cost-to-go guidance of the ranking (Execution.guidance; "
                             "repeatable; default 0: the policy alone)")
    args = parser.parse_args(argv)
    guidances = args.guidance or [0.0]
    temperatures = args.temperature or [1.0]
    problems = [problem for g in guidances for problem in Execution(guidance=g).problems()]
    problems += [problem for t in temperatures
                 for problem in Execution(temperature=t).problems()]
    # The checkpoints are checked against the largest guidance only when every guidance is
    # valid; the other arguments' problems do not hide a checkpoint's.
    guidance_ok = not problems
    if args.shield and "shield" not in (args.execution or []):
        problems.append("--shield applies to --execution shield only: add --execution shield")
    if args.draw < 0:
        problems.append(f"--draw must be >= 0, got {args.draw}")
    if args.per_cell < 1:
        problems.append(f"--per-cell must be >= 1, got {args.per_cell}")
    problems += argument_problems(args.checkpoints, args.threads,
                                  max(guidances) if guidance_ok else 0.0)
    if problems:
        for problem in problems:
            print(f"error: {problem}", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    executions = {"greedy": Execution(decode="greedy"), "sample": Execution(decode="sample"),
                  "shield": Execution(decode="sample", shield="pibt")}
    sets = validation_sets(draw_seed(args.draw), args.per_cell, large_maps=args.large_maps)
    if args.draw or args.per_cell != PER_CELL:
        print(f"validation draw {args.draw} (seed {draw_seed(args.draw)}), "
              f"{args.per_cell} instances per cell")
    # Columns: agents / density of each cell, in order.
    print(f"{'checkpoint':32s} {'execution':28s} "
          + " ".join(f"{s.num_agents}/{s.density:g}" if s.size == SIZE
                     else f"{s.size}:{s.num_agents}/{s.density:g}" for s in sets))
    for name in args.checkpoints:
        for kind in args.execution or ["sample"]:
            shields = (args.shield or ["pibt"]) if kind == "shield" else ["none"]
            variants = [(mask, t, g, shield) for mask in args.mask or ["valid"]
                        for t in (temperatures if kind != "greedy" else [1.0])
                        for g in guidances for shield in shields]
            for mask, t, g, shield in variants:
                execution = dataclasses.replace(executions[kind], mask=mask, temperature=t,
                                                guidance=g, shield=shield)
                row = validate_checkpoint(None if name == "shipped" else name, execution, sets)
                print(row.line(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
