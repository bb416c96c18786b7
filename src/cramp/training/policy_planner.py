"""``cramp.solve(instance, planner="policy", checkpoint=path)``: a trained policy as a planner.

Without ``checkpoint`` the policy shipped inside the package is used
(:func:`cramp.pretrained.default_policy_path`, issue 8). The checkpoint's own config (a YAML
string inside it) rebuilds the network; the weights load with ``torch.load(weights_only=True)``
via :mod:`cramp.training.checkpoint`. The policy then acts greedily (argmax) and decentrally in
the env, one episode, and the executed positions are returned as the expert issue's
:class:`~cramp.experts.solution.Solution` (issue 4, "Contract").
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from cramp.experts.solution import Solution
from cramp.models import CrampModules, build_policy
from cramp.training import checkpoint as ckpt
from cramp.training.config import TrainConfig, build_config
from cramp.training.environment import make_training_env
from cramp.training.rollout import greedy_episodes

PLANNER_NAME = "policy"


@functools.lru_cache(maxsize=8)
def _load(path: str, mtime_ns: int, num_agents: int) -> tuple[TrainConfig, CrampModules]:
    payload = ckpt.load(Path(path))
    cfg = build_config(yaml.safe_load(payload["config_yaml"]))
    modules = build_policy(cfg.model, num_agents)
    modules.network.load_state_dict(payload["model"])
    modules.network.eval()
    return cfg, modules


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.samefile(b)
    except OSError:  # pruned by a concurrent save in between
        return False


def resolve_checkpoint(checkpoint: str | Path | None) -> Path:
    """The checkpoint file that ``checkpoint`` names, as an absolute path.

    ``None`` is the shipped policy (:func:`cramp.pretrained.default_policy_path`, which raises
    ``FileNotFoundError`` when the package holds none). Otherwise ``checkpoint`` may be a run
    dir, its ``checkpoints/`` folder or a ``.pt`` file; for a folder the newest valid checkpoint
    is used (falling back past corrupt ones, as resume does), named by its ``ckpt-<frames>.pt``
    file rather than the ``latest.pt`` link.
    """
    if checkpoint is None:
        # Looked up through the module so tests (and users) can point the default elsewhere.
        from cramp import pretrained

        return pretrained.default_policy_path().resolve()
    path = Path(checkpoint)
    if path.is_dir():
        folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
        found = ckpt.load_latest_valid(folder)
        if found is None:
            raise ckpt.CheckpointError(f"{folder}: no valid checkpoint")
        path = found.path
        # latest.pt is a hard link that the next save swaps; name the step file it points at,
        # which never changes (and says how many frames it holds).
        if path.name == ckpt.LATEST_NAME:
            same = [f for _, f in ckpt.step_checkpoints(folder) if _same_file(f, path)]
            path = same[0] if same else path
    if not path.is_file():
        raise ckpt.CheckpointError(f"{path}: no such checkpoint file")
    return path.resolve()


def load_policy(
    checkpoint: str | Path | None, num_agents: int
) -> tuple[TrainConfig, CrampModules]:
    """The training config and the network of ``checkpoint`` (cached per file version).

    ``checkpoint`` is resolved by :func:`resolve_checkpoint` (``None``: the shipped policy).
    """
    resolved = resolve_checkpoint(checkpoint)
    return _load(str(resolved), resolved.stat().st_mtime_ns, int(num_agents))


def solve_with_policy(
    instance: Any,
    checkpoint: str | Path | None = None,
    collision_system: str = "priority",
    max_steps: int = 256,
    time_limit: float | None = None,
) -> Solution:
    """Run the checkpoint's policy greedily on ``instance`` for at most ``max_steps`` steps.

    ``checkpoint=None`` runs the shipped policy (:mod:`cramp.pretrained`).
    ``success`` is True iff all agents stand on their goals at the end; ``paths`` holds the
    executed positions ``[T+1, A, 2]`` up to that step (or ``max_steps``). ``time_limit`` is
    accepted for API symmetry with the search planners and ignored (the episode length bounds
    the work). ``info`` carries the collision counts by type and the executed moves.
    """
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
    if collision_system not in ("priority", "soft"):
        raise ValueError(
            f"collision_system must be 'priority' or 'soft', got {collision_system!r}"
        )
    start = time.perf_counter()
    resolved = resolve_checkpoint(checkpoint)
    cfg, modules = load_policy(resolved, int(instance.num_agents))
    env_cfg = dataclasses.replace(cfg.env, collision_system=collision_system, max_steps=max_steps)
    env = make_training_env(env_cfg, cfg.model, 1, seed=0, instances=[instance])
    with torch.random.fork_rng(devices=[]):
        result = greedy_episodes(env, modules.greedy_policy, max_steps)
    env.close()
    steps = int(result.steps[0])
    paths = result.paths[: steps + 1, 0]
    collisions = result.collisions[0]
    return Solution.from_paths(
        PLANNER_NAME,
        paths,
        np.asarray(instance.goals),
        success=bool(result.success[0]),
        runtime_s=time.perf_counter() - start,
        info={
            "checkpoint": str(resolved),
            "collision_system": collision_system,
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
) -> tuple[np.ndarray, dict[str, Any]]:
    """The ``cramp.planning`` registry form: ``(paths, info)`` for ``solve(planner="policy")``.

    ``checkpoint=None`` (the default) is the shipped policy; ``info["checkpoint"]`` names the
    file that was used. ``cramp.solve`` then validates the paths and builds the ``Solution``;
    ``success`` there is "all agents on their goals at the last step", the same as
    :func:`solve_with_policy`.
    """
    sol = solve_with_policy(instance, checkpoint, collision_system, max_steps, time_limit)
    return sol.paths, {**sol.info, "success": sol.success, "steps": sol.num_steps}


def register() -> None:
    """Register ``planner="policy"`` with ``cramp.planning`` (idempotent)."""
    from cramp.planning import register_planner

    register_planner(
        PLANNER_NAME,
        "cramp.training.policy_planner:plan",
        options=("checkpoint", "collision_system", "max_steps"),
        collision_free=False,
        replace=True,
    )
