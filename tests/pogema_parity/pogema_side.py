"""POGEMA 1.4 side of the collision-rule parity check; runs only inside the throw-away venv.

Reads one JSON document from stdin:
    {"obs_radius": int, "cases": [{"map": [[0|1, ...], ...],   # rows, 1 = obstacle
                                   "starts": [[row, col], ...], "goals": [[row, col], ...],
                                   "collision_system": "priority" | "soft",
                                   "actions": [[a_0, ..., a_{A-1}], ...]}, ...]}
Actions use cramp's numbering (0 stay, 1 up, 2 down, 3 left, 4 right), which is also POGEMA's
``MOVES`` order, so they pass through unchanged. Writes to stdout:
    {"pogema_version": str, "trajectories": [[[[row, col], ...] per step 0..T], ...]}
Positions are reported in map coordinates (POGEMA's obs_radius padding removed). POGEMA's own
(x, y) is (row, col), the same convention as cramp's.

Deliberately stdlib + pogema only: this file must not import cramp (different numpy/pydantic).
"""

from __future__ import annotations

import json
import sys

import pogema
from pogema import GridConfig, pogema_v0


def run_case(case: dict, obs_radius: int) -> list[list[list[int]]]:
    steps = len(case["actions"])
    config = GridConfig(
        map=case["map"],
        agents_xy=[tuple(cell) for cell in case["starts"]],
        targets_xy=[tuple(cell) for cell in case["goals"]],
        num_agents=len(case["starts"]),
        collision_system=case["collision_system"],
        on_target="nothing",
        obs_radius=obs_radius,
        # One spare step so the time limit never ends the episode inside the sequence.
        max_episode_steps=steps + 1,
        seed=0,
    )
    env = pogema_v0(grid_config=config)
    env.reset()
    trajectory = [env.get_agents_xy(ignore_borders=True)]
    for joint_action in case["actions"]:
        env.step(list(joint_action))
        trajectory.append(env.get_agents_xy(ignore_borders=True))
    return [[[int(r), int(c)] for r, c in step] for step in trajectory]


def main() -> int:
    request = json.load(sys.stdin)
    obs_radius = int(request.get("obs_radius", 5))
    trajectories = [run_case(case, obs_radius) for case in request["cases"]]
    json.dump({"pogema_version": pogema.__version__, "trajectories": trajectories}, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
