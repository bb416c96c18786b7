"""Compare cramp.envs.rules with POGEMA 1.4 on random maps and random joint actions.

POGEMA runs in the throw-away venv made by ``make_venv.sh`` (it pins pydantic<2 and numpy<=1.26,
so it is never a cramp dependency); ``pogema_side.py`` replays the cases there. Each joint step
is checked from POGEMA's own state: cramp resolves ``positions[t]`` with ``actions[t]`` and must
give POGEMA's ``positions[t + 1]`` exactly, so zero mismatches means identical rollouts.

Usage (from the repository root):
    python -m tests.pogema_parity.parity --cases 300 --steps 30 --seed 0
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cramp.envs.rules import collision_system_code, resolve_moves

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parents[1]
DEFAULT_VENV = REPO_ROOT / ".pogema-venv"
SYSTEMS = ("priority", "soft")


def pogema_venv() -> Path:
    return Path(os.environ.get("POGEMA_VENV", DEFAULT_VENV))


def ensure_pogema_venv(timeout_s: float = 900.0) -> tuple[Path | None, str]:
    """Create the venv if needed; return (python path, "") or (None, why it is unavailable)."""
    venv = pogema_venv()
    try:
        result = subprocess.run(
            ["bash", str(HERE / "make_venv.sh"), str(venv)],
            capture_output=True, text=True, timeout=timeout_s, check=False,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"could not run make_venv.sh: {exc}"
    if result.returncode != 0:
        tail = (result.stderr or result.stdout).strip().splitlines()[-3:]
        return None, f"make_venv.sh failed (exit {result.returncode}): {' | '.join(tail)}"
    return venv / "bin" / "python", ""


def random_case(rng: np.random.Generator, system: str, steps: int) -> dict:
    """A random map 6-20 cells a side, density 0-0.3, 2-32 agents, uniformly random actions."""
    height, width = (int(v) for v in rng.integers(6, 21, size=2))
    density = float(rng.uniform(0.0, 0.3))
    grid = rng.random((height, width)) < density
    free = np.flatnonzero(~grid.ravel())
    num_agents = int(min(rng.integers(2, 33), free.size))
    starts = rng.choice(free, size=num_agents, replace=False)
    goals = rng.choice(free, size=num_agents, replace=False)
    return {
        "map": grid.astype(int).tolist(),
        "starts": [[int(c // width), int(c % width)] for c in starts],
        "goals": [[int(c // width), int(c % width)] for c in goals],
        "collision_system": system,
        "actions": rng.integers(0, 5, size=(steps, num_agents)).tolist(),
    }


def run_pogema(python: Path, cases: list[dict], obs_radius: int = 5) -> list:
    request = json.dumps({"obs_radius": obs_radius, "cases": cases})
    result = subprocess.run(
        [str(python), str(HERE / "pogema_side.py")],
        input=request, capture_output=True, text=True, check=False,
    )
    if result.returncode != 0:
        raise RuntimeError(f"pogema_side.py failed (exit {result.returncode}):\n{result.stderr}")
    reply = json.loads(result.stdout)
    if reply["pogema_version"] != "1.4.0":
        raise RuntimeError(f"expected pogema 1.4.0 in {python}, found {reply['pogema_version']}")
    return reply["trajectories"]


@dataclass
class ParityReport:
    joint_steps: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SYSTEMS, 0))
    agent_steps: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SYSTEMS, 0))
    mismatches: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SYSTEMS, 0))
    first_mismatches: list[str] = field(default_factory=list)

    def summary(self) -> str:
        return "\n".join(
            f"{system}: {self.joint_steps[system]} joint steps ({self.agent_steps[system]} "
            f"agent-steps) compared, {self.mismatches[system]} mismatches"
            for system in SYSTEMS
        )


def compare(cases: list[dict], trajectories: list, report: ParityReport) -> None:
    for index, (case, trajectory) in enumerate(zip(cases, trajectories, strict=True)):
        system = case["collision_system"]
        grid = np.array(case["map"], dtype=bool)[None]
        heights, widths = np.array([grid.shape[1]]), np.array([grid.shape[2]])
        poses = np.array(trajectory, dtype=np.int64)  # [T + 1, A, 2]
        if not np.array_equal(poses[0], np.array(case["starts"])):
            raise RuntimeError(f"case {index}: POGEMA did not start the agents where asked")
        for t, actions in enumerate(case["actions"]):
            new, _ = resolve_moves(poses[t][None], np.array([actions]), grid, heights, widths,
                                   collision_system_code(system))
            report.joint_steps[system] += 1
            report.agent_steps[system] += len(actions)
            if not np.array_equal(new[0], poses[t + 1]):
                report.mismatches[system] += 1
                if len(report.first_mismatches) < 5:
                    wrong = np.flatnonzero((new[0] != poses[t + 1]).any(axis=1)).tolist()
                    report.first_mismatches.append(
                        f"case {index} ({system}) step {t}: agents {wrong} differ; "
                        f"positions {poses[t].tolist()}, actions {actions}, "
                        f"pogema {poses[t + 1].tolist()}, cramp {new[0].tolist()}"
                    )


def run_parity(python: Path, num_cases: int, steps: int, seed: int) -> ParityReport:
    """num_cases random cases per collision system, `steps` joint steps each."""
    rng = np.random.default_rng(seed)
    report = ParityReport()
    for system in SYSTEMS:
        cases = [random_case(rng, system, steps) for _ in range(num_cases)]
        compare(cases, run_pogema(python, cases), report)
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=300, help="random cases per system")
    parser.add_argument("--steps", type=int, default=30, help="joint steps per case")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    python, why = ensure_pogema_venv()
    if python is None:
        print(f"POGEMA venv unavailable: {why}", file=sys.stderr)
        return 2
    report = run_parity(python, args.cases, args.steps, args.seed)
    print(report.summary())
    for line in report.first_mismatches:
        print("  " + line)
    return 1 if any(report.mismatches.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
