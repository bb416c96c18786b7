"""``cramp.solve(instance, planner="policy", ...)``: a trained policy executed as a planner.

Without ``checkpoint`` the policy shipped inside the package is used
(:func:`cramp.policy.pretrained.default_policy_path`). The network is rebuilt from the file's
stored config, acts decentrally in the env for one episode under the chosen `Execution`
(decoding, mask, shield; :mod:`cramp.policy.decoding`), and the executed positions come back as
a :class:`~cramp.experts.solution.Solution`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cramp.contracts import COLLISION_SYSTEMS
from cramp.experts.registry import register_planner
from cramp.experts.solution import Solution
from cramp.models import policy_transforms
from cramp.policy.decoding import Execution, acting_policy, check_guidance
from cramp.policy.loading import load_policy, resolve_checkpoint
from cramp.policy.rollout import episode_env, run_episodes
from cramp.policy.threads import inference_threads, torch_threads

__all__ = [
    "EXECUTION_OPTIONS",
    "PLANNER_NAME",
    "check_options",
    "check_planner_options",
    "plan",
    "solve_with_policy",
]

PLANNER_NAME = "policy"
EXECUTION_OPTIONS = ("decode", "temperature", "mask", "shield", "seed", "guidance")
"""The `Execution` keywords ``planner="policy"`` accepts besides the protocol ones."""


def _check_protocol(collision_system: Any, max_steps: Any) -> list[str]:
    out = []
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        out.append(f"argument 'max_steps' must be an integer >= 1, got {max_steps!r}")
    if collision_system not in COLLISION_SYSTEMS:
        out.append(
            f"argument 'collision_system': unknown value {collision_system!r}; "
            f"allowed: {', '.join(COLLISION_SYSTEMS)}"
        )
    return out


def check_options(
    *,
    collision_system: Any = "priority",
    max_steps: Any = 256,
    checkpoint: Any = None,
    **execution: Any,
) -> Execution:
    """The `Execution` these options describe; ``ValueError`` naming every bad argument (and
    its allowed values) before any file is read or episode run."""
    problems = _check_protocol(collision_system, max_steps)
    chosen = Execution(**execution)
    problems += chosen.problems()
    try:
        inference_threads()  # a bad CRAMP_TORCH_THREADS is named before anything runs
    except ValueError as err:
        problems.append(str(err))
    if problems:
        raise ValueError("; ".join(problems))
    return chosen


def solve_with_policy(
    instance: Any,
    checkpoint: str | Path | None = None,
    collision_system: str = "priority",
    max_steps: int = 256,
    time_limit: float | None = None,
    *,
    decode: str = "sample",
    temperature: float = 1.0,
    mask: str = "valid",
    shield: str = "none",
    seed: int = 0,
    guidance: float = 0.0,
    threads: int | None = None,
) -> Solution:
    """Run the checkpoint's policy on ``instance`` for at most ``max_steps`` steps.

    ``checkpoint=None`` runs the shipped policy. ``decode`` / ``temperature`` / ``mask`` /
    ``shield`` / ``seed`` / ``guidance`` choose the execution (`Execution`; same seed, same
    paths).
    ``success`` is True iff all agents stand on their goals at the end; ``paths`` holds the
    executed positions ``[T+1, A, 2]`` up to that step (or ``max_steps``). ``time_limit`` is
    accepted for symmetry with the search planners and ignored (the episode length bounds the
    work). ``info`` carries the collision counts by type, the executed moves and the execution.

    ``threads``: torch intra-op threads while the episode runs (default 1, or
    ``CRAMP_TORCH_THREADS``; :mod:`cramp.policy.threads`); the caller's count is restored
    afterwards. The network runs as one plain-tensor module with the TensorDict modules'
    exact outputs (:mod:`cramp.policy.fast`).
    """
    execution = check_options(
        collision_system=collision_system, max_steps=max_steps, decode=decode,
        temperature=temperature, mask=mask, shield=shield, seed=seed, guidance=guidance,
    )
    inference_threads(threads)
    start = time.perf_counter()
    with torch_threads(threads):
        resolved = resolve_checkpoint(checkpoint)
        num_agents = int(instance.num_agents)
        stored, modules = load_policy(resolved, num_agents)
        check_guidance(execution, stored.env.heuristic_channels, str(resolved))
        env = episode_env(
            [instance], stored.env, collision_system, max_steps,
            transform=policy_transforms(stored.model, num_agents),
        )
        with torch.random.fork_rng(devices=[]):
            result = run_episodes(
                env, acting_policy(modules, execution, stored.env.fov), max_steps,
                shield=execution.shielded, swap=execution.swap,
            )
        env.close()
    steps = int(result.steps[0])
    collisions = result.collisions[0]
    return Solution.from_paths(
        PLANNER_NAME,
        result.paths[: steps + 1, 0],
        np.asarray(instance.goals),
        success=bool(result.success[0]),
        runtime_s=time.perf_counter() - start,
        info={
            "checkpoint": str(resolved),
            "collision_system": collision_system,
            "execution": execution.label(),
            "collisions_agent": int(collisions[0]),
            "collisions_obstacle": int(collisions[1]),
            "collisions_bounds": int(collisions[2]),
            "moves": int(result.moves[0]),
        },
    )


def plan(
    instance: Any,
    *,
    time_limit: float,
    checkpoint: str | Path | None = None,
    collision_system: str = "priority",
    max_steps: int = 256,
    **execution: Any,
) -> tuple[np.ndarray | None, dict[str, Any]]:
    """The registry form (:mod:`cramp.experts.registry`): ``(paths, info)`` for
    ``solve(planner="policy")``.

    ``checkpoint=None`` (the default) is the shipped policy; ``info["checkpoint"]`` names the
    file that was used. ``cramp.solve`` then validates the paths and builds the ``Solution``;
    ``success`` there is "all agents on their goals at the last step", as here.
    """
    sol = solve_with_policy(
        instance, checkpoint, collision_system, max_steps, time_limit, **execution
    )
    return sol.paths, {**sol.info, "success": sol.success, "steps": sol.num_steps}


def check_planner_options(options: dict[str, Any]) -> None:
    """The registry's option check for ``planner="policy"`` (see `check_options`)."""
    check_options(**options)


# ``planner="policy"`` for `cramp.solve`, registered by this package (``cramp.planning``
# declares the name so that importing it does not import torch). The executed paths may fail to
# reach the goals but never conflict (the env's collision system forbids it), hence not
# "collision free".
register_planner(
    PLANNER_NAME,
    plan,
    options=("checkpoint", "collision_system", "max_steps", *EXECUTION_OPTIONS),
    collision_free=False,
    check=check_planner_options,
    kind="learned",
)
