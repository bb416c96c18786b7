"""The env each collector worker builds: grid world + policy transforms + demonstrations.

:func:`make_training_env` is a module-level function of plain, picklable arguments, so
``functools.partial(make_training_env, ...)`` can be shipped to spawned worker processes
(torchrl sets the ``spawn`` start method; notes, pitfall 10).
"""

from __future__ import annotations

import functools
import multiprocessing
import signal
from collections.abc import Callable, Sequence
from typing import Any

from torchrl.envs import RewardSum, TransformedEnv

from cramp.models import ModelConfig, policy_transforms
from cramp.training.config import ExpertConfig, TrainEnvConfig
from cramp.training.demonstrations import DemonstrationTransform

EPISODE_REWARD = ("agents", "episode_reward")


def _ignore_interrupts_in_workers() -> None:
    # Ctrl-C reaches the whole process group; only the learner must react to it (it checkpoints
    # and shuts the workers down). A worker killed by SIGINT would turn a clean stop into a crash.
    if multiprocessing.parent_process() is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def make_training_env(
    env_cfg: TrainEnvConfig,
    model_cfg: ModelConfig,
    num_envs: int,
    seed: int,
    expert_cfg: ExpertConfig | None = None,
    instances: Sequence[Any] | None = None,
    device: str = "cpu",
) -> TransformedEnv:
    """Batched env of ``num_envs`` random instances (or the given ``instances``) with the
    transforms the CRAMP policy needs, episode returns, and (when ``expert_cfg.p_demo > 0``)
    demonstration episodes (Paper III-C)."""
    from cramp.envs import make_env

    _ignore_interrupts_in_workers()
    if instances is not None:
        base = make_env(instances=list(instances), seed=seed, config=env_cfg.rules(), device=device)
    else:
        base = make_env(
            num_envs=num_envs,
            num_agents=env_cfg.num_agents,
            size=env_cfg.size,
            density=env_cfg.density,
            seed=seed,
            config=env_cfg.rules(),
            device=device,
        )
    num_agents = base.num_agents
    env = TransformedEnv(base, policy_transforms(model_cfg, num_agents))
    env.append_transform(
        RewardSum(in_keys=[("agents", "reward")], out_keys=[EPISODE_REWARD], reset_keys=["_reset"])
    )
    if expert_cfg is not None and expert_cfg.p_demo > 0:
        env.append_transform(
            DemonstrationTransform(
                num_envs=base.batch_size[0],
                num_agents=num_agents,
                p_demo=expert_cfg.p_demo,
                planner=expert_cfg.planner,
                time_limit=expert_cfg.time_limit,
                inflation=expert_cfg.inflation,
                collision_system=base.world.config.collision_system,
            )
        )
    return env


def env_factory(
    env_cfg: TrainEnvConfig,
    model_cfg: ModelConfig,
    num_envs: int,
    seed: int,
    expert_cfg: ExpertConfig | None = None,
) -> Callable[[], TransformedEnv]:
    """A picklable zero-argument constructor for collector workers."""
    return functools.partial(
        make_training_env, env_cfg, model_cfg, num_envs, seed, expert_cfg
    )
