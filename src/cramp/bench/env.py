"""``python -m cramp.bench env``: agent-steps per second of the grid world (docs/performance.md).

Three measurements per configuration (map size x obstacle density x agents x envs x system),
all with uniformly random actions and, by default, one thread:

* ``kernel``: ``cramp.envs.rules.resolve_moves`` alone, the collision systems of Paper III-A/B.
* ``env``: the full TorchRL env from ``cramp.envs.make_env`` (observations, masks, rewards,
  blocking labels, neighbour graph), driven by ``--loop``: ``maybe_reset`` (default;
  ``env.step_and_maybe_reset``, automatic resets at ``--max-steps`` included) and/or
  ``step_mdp`` (the plain user loop ``td = step_mdp(env.step(td))`` with TorchRL's free
  ``step_mdp``, no resets).
* ``pogema`` (with ``--pogema``): POGEMA 1.4 with ``on_target='nothing'`` and ``obs_radius=5``
  on the same size, density, agent count and collision system, timed in a subprocess of its
  throw-away venv (``tests/pogema_parity/make_venv.sh``; never a cramp dependency). POGEMA is one
  env per process, so its figure is single-env agent-steps/s, the per-core rate to compare.

Each figure is the best of ``--repeats`` timed runs after a warm-up, because the machines this
runs on are shared and interference only ever slows a run down; the ``cpu/wall`` column shows how
much of the wall time the process actually got (well below 1.0 means another job interfered).

``--cases 20x8 80x1024x4 ...`` times chosen (map side x agents [x envs]) pairs instead of the
product of ``--sizes`` x ``--agents`` x ``--num-envs``; with several ``--blocking`` modes a second
table gives each mode's rate relative to ``off`` (the cost of the blocking labels).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cramp.envs.rules import COLLISION_SYSTEMS, collision_system_code, resolve_moves

# Timing loop run inside POGEMA's venv: stdlib, numpy and pogema only (it cannot import cramp).
# It reads the configurations as JSON on stdin and prints agent-steps/s and CPU/wall per config.
_POGEMA_TIMER = r"""
import json, sys, time
import numpy as np
from pogema import GridConfig, pogema_v0

request = json.load(sys.stdin)
results = []
def time_job(job):
    best = None
    for repeat in range(request["repeats"]):
        config = GridConfig(size=job["size"], density=job["density"], num_agents=job["agents"],
                            obs_radius=5, seed=100 + repeat, on_target="nothing",
                            collision_system=job["system"],
                            max_episode_steps=request["steps"] + request["warmup"] + 1)
        env = pogema_v0(grid_config=config)
        env.reset()
        rng = np.random.default_rng(repeat)
        actions = rng.integers(0, 5, size=(request["steps"] + request["warmup"], job["agents"]))
        for joint in actions[:request["warmup"]]:
            env.step(joint.tolist())
        timed = [joint.tolist() for joint in actions[request["warmup"]:]]
        wall, cpu = time.perf_counter(), time.process_time()
        for joint in timed:
            env.step(joint)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        rate = len(timed) * job["agents"] / (cpu if request["clock"] == "cpu" else wall)
        if best is None or rate > best[0]:
            best = (rate, cpu / wall)
    return {"agent_steps_per_s": best[0], "cpu_over_wall": best[1]}

for job in request["jobs"]:
    try:
        results.append(time_job(job))
    except Exception as exc:  # e.g. POGEMA's generator cannot place that many agents
        results.append({"error": f"{type(exc).__name__}: {exc}"})
json.dump(results, sys.stdout)
"""


LOOPS = ("maybe_reset", "step_mdp")
"""How the env is driven: ``env.step_and_maybe_reset`` (auto-resets) or the plain user loop
``td = step_mdp(env.step(td))``."""


@dataclass(frozen=True)
class Config:
    size: int
    density: float
    agents: int
    envs: int
    system: str
    blocking: str | None = None  # EnvConfig.blocking for the full env; None = its default
    loop: str = "maybe_reset"


@dataclass
class Timing:
    agent_steps_per_s: float
    cpu_over_wall: float


@dataclass
class Row:
    config: Config
    kernel: Timing
    env: Timing | None = None
    env_error: str = ""
    pogema: Timing | None = None
    pogema_error: str = ""


def set_threads(threads: int) -> None:
    """One thread by default: OpenMP spinning makes small ops 10x slower on a busy 2-core box."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import numba
    import torch

    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]


def best_of(run: Callable[[], int], repeats: int, clock: str) -> Timing:
    """Time `run` (which returns the agent-steps it made) `repeats` times; keep the fastest.

    ``clock="cpu"`` divides by this process's CPU time instead of wall time: on a shared machine
    that is the single-thread rate the code would get alone (use it with ``--threads 1`` only).
    """
    best: Timing | None = None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        agent_steps = run()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        timing = Timing(agent_steps / (cpu if clock == "cpu" else wall), cpu / wall)
        if best is None or timing.agent_steps_per_s > best.agent_steps_per_s:
            best = timing
    assert best is not None
    return best


def random_batch(config: Config, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle maps at the density and distinct free start cells (connectivity is irrelevant to
    the collision kernel, so none is enforced)."""
    cells = config.size * config.size
    obstacles = np.zeros((config.envs, config.size, config.size), dtype=bool)
    positions = np.zeros((config.envs, config.agents, 2), dtype=np.int64)
    for b in range(config.envs):
        grid = rng.random(cells) < config.density
        free = np.flatnonzero(~grid)
        if free.size < config.agents:
            raise ValueError(
                f"a {config.size}x{config.size} map at density {config.density} has {free.size} "
                f"free cells, too few for {config.agents} agents"
            )
        chosen = rng.choice(free, size=config.agents, replace=False)
        obstacles[b] = grid.reshape(config.size, config.size)
        positions[b, :, 0] = chosen // config.size
        positions[b, :, 1] = chosen % config.size
    return obstacles, positions


def time_kernel(config: Config, steps: int, warmup: int, repeats: int, seed: int,
                clock: str) -> Timing:
    rng = np.random.default_rng(seed)
    obstacles, start = random_batch(config, rng)
    sizes = np.full(config.envs, config.size, dtype=np.int64)
    system = collision_system_code(config.system)
    actions = rng.integers(0, 5, size=(steps, config.envs, config.agents))

    def run(num_steps: int = steps) -> int:
        positions = start
        for t in range(num_steps):
            positions, _ = resolve_moves(positions, actions[t], obstacles, sizes, sizes, system)
        return num_steps * config.envs * config.agents

    run(min(warmup, steps))
    return best_of(run, repeats, clock)


def time_env(config: Config, steps: int, warmup: int, repeats: int, seed: int,
             max_steps: int, clock: str) -> Timing:
    import torch

    from cramp.envs import make_env

    options: dict[str, Any] = {} if config.blocking is None else {"blocking": config.blocking}
    env = make_env(num_envs=config.envs, num_agents=config.agents, size=config.size,
                   density=config.density, seed=seed, max_steps=max_steps,
                   collision_system=config.system, **options)
    generator = torch.Generator().manual_seed(seed)
    actions = torch.randint(0, 5, (steps, config.envs, config.agents), generator=generator)
    state = {"td": env.reset()}
    if config.loop not in LOOPS:
        raise ValueError(f"loop must be one of {LOOPS}, got {config.loop!r}")

    def run(num_steps: int = steps) -> int:
        td = state["td"]
        if config.loop == "step_mdp":
            from torchrl.envs.utils import step_mdp

            for t in range(num_steps):
                td.set(("agents", "action"), actions[t])
                td = step_mdp(env.step(td))
        else:
            for t in range(num_steps):
                td.set(("agents", "action"), actions[t])
                _, td = env.step_and_maybe_reset(td)
        state["td"] = td
        return num_steps * config.envs * config.agents

    run(min(warmup, steps))
    return best_of(run, repeats, clock)


def find_pogema_python(explicit: str | None) -> Path:
    """The POGEMA venv's python: --pogema-python, $POGEMA_VENV, or .pogema-venv in the working
    directory or the source checkout (created with make_venv.sh when the checkout has it)."""
    if explicit:
        path = Path(explicit)
        if not path.exists():
            raise FileNotFoundError(f"--pogema-python {explicit}: no such file")
        return path
    checkout = Path(__file__).resolve().parents[3]
    candidates = [Path(os.environ["POGEMA_VENV"])] if os.environ.get("POGEMA_VENV") else []
    candidates += [Path.cwd() / ".pogema-venv", checkout / ".pogema-venv"]
    for venv in candidates:
        if (venv / "bin" / "python").exists():
            return venv / "bin" / "python"
    script = checkout / "tests" / "pogema_parity" / "make_venv.sh"
    if not script.exists():
        raise FileNotFoundError(
            "no POGEMA venv found (looked in $POGEMA_VENV, ./.pogema-venv) and no "
            "tests/pogema_parity/make_venv.sh to create one; pass --pogema-python"
        )
    venv = candidates[0] if os.environ.get("POGEMA_VENV") else checkout / ".pogema-venv"
    subprocess.run(["bash", str(script), str(venv)], check=True)
    return venv / "bin" / "python"


def time_pogema(python: Path, configs: Sequence[Config], steps: int, warmup: int,
                repeats: int, threads: int, clock: str) -> list[Timing | str]:
    """Best POGEMA timing per config, or the error POGEMA raised for it (as text)."""
    jobs = [{"size": c.size, "density": c.density, "agents": c.agents, "system": c.system}
            for c in configs]
    request = json.dumps({"jobs": jobs, "steps": steps, "warmup": warmup, "repeats": repeats,
                          "clock": clock})
    result = subprocess.run(
        [str(python), "-c", _POGEMA_TIMER], input=request, capture_output=True, text=True,
        env=os.environ | {"OMP_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": str(threads)},
        check=False,
    )
    if result.returncode != 0:
        raise RuntimeError(f"POGEMA timing failed in {python}:\n{result.stderr.strip()}")
    return [r["error"] if "error" in r else Timing(r["agent_steps_per_s"], r["cpu_over_wall"])
            for r in json.loads(result.stdout)]


def _rate(timing: Timing | None) -> str:
    return "–" if timing is None else f"{timing.agent_steps_per_s / 1e6:.3f} M"


def format_table(rows: Sequence[Row], threads: int, clock: str) -> str:
    header = ("| map | density | agents | envs | system | blocking | loop | kernel agent-steps/s | "
              "env agent-steps/s | POGEMA agent-steps/s | env / POGEMA | kernel / POGEMA | "
              "cpu/wall (kernel, env, POGEMA) |")
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for row in rows:
        c = row.config
        env_rate = _rate(row.env) if row.env is not None else (
            f"– ({row.env_error})" if row.env_error else "–")
        pogema_rate = _rate(row.pogema) if not row.pogema_error else (
            f"– ({row.pogema_error.split(':')[0]})")
        ratios = []
        for timing in (row.env, row.kernel):
            if timing is None or row.pogema is None:
                ratios.append("–")
            else:
                ratios.append(f"{timing.agent_steps_per_s / row.pogema.agent_steps_per_s:.1f}x")
        cpu = ", ".join("–" if t is None else f"{t.cpu_over_wall:.2f}"
                        for t in (row.kernel, row.env, row.pogema))
        lines.append(f"| {c.size}x{c.size} | {c.density:g} | {c.agents} | {c.envs} | {c.system} "
                     f"| {c.blocking or 'default'} | {c.loop} | {_rate(row.kernel)} | {env_rate} "
                     f"| {pogema_rate} | {ratios[0]} | {ratios[1]} | {cpu} |")
    lines.append("")
    lines.append(f"threads: {threads}; clock: {clock} time; figures are the best of the timed "
                 "repeats; POGEMA: one env, on_target='nothing', obs_radius=5.")
    labels = format_label_cost(rows)
    if labels:
        lines += ["", labels]
    return "\n".join(lines)


def format_label_cost(rows: Sequence[Row]) -> str:
    """Each blocking mode's env rate next to the same configuration with ``blocking="off"``
    (empty when no row has labels off)."""
    off = {_env_key(row.config): row.env for row in rows
           if row.config.blocking == "off" and row.env is not None}
    lines = []
    for row in rows:
        c = row.config
        base = off.get(_env_key(c))
        if c.blocking == "off" or base is None or row.env is None:
            continue
        slowdown = base.agent_steps_per_s / row.env.agent_steps_per_s
        vs_pogema = ("–" if row.pogema is None else
                     f"{row.env.agent_steps_per_s / row.pogema.agent_steps_per_s:.1f}x")
        lines.append(f"| {c.size}x{c.size} | {c.agents} | {c.envs} | {c.system} | {c.loop} "
                     f"| {c.blocking or 'default'} | {_rate(row.env)} | {_rate(base)} "
                     f"| {slowdown:.2f}x | {vs_pogema} |")
    if not lines:
        return ""
    header = ("| map | agents | envs | system | loop | blocking | env agent-steps/s | "
              "env with blocking off | off / this (label cost) | this / POGEMA |")
    return "\n".join([header, "|" + "---|" * (header.count("|") - 1), *lines])


def _env_key(config: Config) -> tuple:
    """A configuration without its blocking mode (rows that differ only in the labels)."""
    return (config.size, config.density, config.agents, config.envs, config.system, config.loop)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m cramp.bench env",
        description="Agent-steps/s of the collision kernel, the full env and (optionally) POGEMA.",
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=[20], help="map side lengths")
    parser.add_argument("--agents", type=int, nargs="+", default=[64], help="agents per env")
    parser.add_argument("--densities", type=float, nargs="+", default=[0.3])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[64], help="batch sizes")
    parser.add_argument("--collision-system", choices=[*COLLISION_SYSTEMS, "both"],
                        default="both")
    parser.add_argument("--steps", type=int, default=200, help="timed joint steps per repeat")
    parser.add_argument("--warmup", type=int, default=20, help="untimed steps first")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats; best is kept")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=256, help="env episode length")
    parser.add_argument("--blocking", nargs="+", default=[None], metavar="MODE",
                        help="EnvConfig.blocking modes for the full env (all, on_goal, off); "
                             "default: make_env's default")
    parser.add_argument("--loop", nargs="+", choices=LOOPS, default=["maybe_reset"],
                        help="how the env is driven: step_and_maybe_reset, or the plain "
                             "td = step_mdp(env.step(td)) loop")
    parser.add_argument("--cases", nargs="+", default=None, metavar="SIZExAGENTS[xENVS]",
                        help="time these (map side, agents[, envs]) pairs instead of the "
                             "product of --sizes, --agents and --num-envs, e.g. 20x8 80x1024x4")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                        help="divide by wall time, or by process CPU time (a shared machine's "
                             "single-thread rate; POGEMA is timed the same way)")
    parser.add_argument("--no-env", action="store_true", help="time the kernel only")
    parser.add_argument("--pogema", action="store_true", help="time POGEMA 1.4 side by side")
    parser.add_argument("--pogema-steps", type=int, default=600,
                        help="timed POGEMA env-steps per repeat (one env)")
    parser.add_argument("--pogema-python", default=None, help="python of the POGEMA venv")
    parser.add_argument("--output", default=None, help="also write the markdown table here")
    args = parser.parse_args(argv)
    for name in ("sizes", "agents", "num_envs"):
        bad = [v for v in getattr(args, name) if v < 1]
        if bad:
            parser.error(f"--{name.replace('_', '-')} must be positive, got {bad}")
    bad_densities = [d for d in args.densities if not 0.0 <= d < 1.0]
    if bad_densities:
        parser.error(f"--densities must lie in [0, 1), got {bad_densities}")
    for name in ("steps", "repeats", "threads", "max_steps", "pogema_steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.clock == "cpu" and args.threads != 1:
        parser.error("--clock cpu measures one thread's rate; use it with --threads 1")
    if args.cases is not None:
        try:
            args.cases = [parse_case(text, args.num_envs) for text in args.cases]
        except ValueError as exc:
            parser.error(str(exc))
    return args


def parse_case(text: str, default_envs: Sequence[int]) -> list[tuple[int, int, int]]:
    """``"80x1024"`` -> ``[(80, 1024, B) for B in default_envs]``; ``"80x1024x4"`` ->
    ``[(80, 1024, 4)]``."""
    parts = text.lower().split("x")
    try:
        values = [int(part) for part in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or min(values) < 1:
        raise ValueError(f"--cases entries are SIZExAGENTS or SIZExAGENTSxENVS (positive "
                         f"integers), got {text!r}")
    envs = [values[2]] if len(values) == 3 else list(default_envs)
    return [(values[0], values[1], b) for b in envs]


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    set_threads(args.threads)
    systems = list(COLLISION_SYSTEMS) if args.collision_system == "both" else [
        args.collision_system]
    if args.cases is None:
        shapes = list(itertools.product(args.sizes, args.agents, args.num_envs))
    else:
        shapes = [shape for case in args.cases for shape in case]
    configs = [Config(size, density, agents, envs, system, blocking, loop)
               for (size, agents, envs), density, system, blocking, loop in itertools.product(
                   shapes, args.densities, systems, args.blocking, args.loop)]
    rows = []
    skipped: list[str] = []
    failed: set[Config] = set()
    kernel_timings: dict[Config, Timing] = {}  # blocking does not touch the kernel: time it once
    for config in configs:
        kernel_config = Config(config.size, config.density, config.agents, config.envs,
                               config.system)
        if kernel_config in failed:
            continue
        if kernel_config not in kernel_timings:
            try:
                kernel_timings[kernel_config] = time_kernel(config, args.steps, args.warmup,
                                                            args.repeats, args.seed, args.clock)
            except ValueError as exc:  # too many agents for the map: skip, keep the others
                skipped.append(f"{config.size}x{config.size} d{config.density:g} "
                               f"A{config.agents}: {exc}")
                print(f"skipped {config}: {exc}", file=sys.stderr, flush=True)
                failed.add(kernel_config)
                continue
        row = Row(config, kernel_timings[kernel_config])
        if not args.no_env:
            try:
                row.env = time_env(config, args.steps, args.warmup, args.repeats, args.seed,
                                   args.max_steps, args.clock)
            except ImportError as exc:  # the env module is optional for a kernel-only checkout
                row.env_error = f"make_env unavailable: {exc}"
        rows.append(row)
        print(f"done {config}", file=sys.stderr, flush=True)
    if args.pogema:
        python = find_pogema_python(args.pogema_python)
        # POGEMA has no batch: one job per (size, density, agents, system), shared by all B.
        unique = list(dict.fromkeys(Config(r.config.size, r.config.density, r.config.agents, 1,
                                           r.config.system) for r in rows))
        timings = dict(zip(unique, time_pogema(python, unique, args.pogema_steps, args.warmup,
                                               args.repeats, args.threads, args.clock),
                           strict=True))
        for row in rows:
            c = row.config
            timing = timings[Config(c.size, c.density, c.agents, 1, c.system)]
            if isinstance(timing, str):
                row.pogema_error = timing
            else:
                row.pogema = timing
    table = format_table(rows, args.threads, args.clock)
    if skipped:
        table += "\n" + "\n".join(f"skipped {line}" for line in dict.fromkeys(skipped))
    print(table)
    if args.output:
        Path(args.output).write_text(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
