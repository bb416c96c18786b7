"""Executing a decentralised policy on an instance set (Paper IV: greedy actions, one episode
per instance) and the baseline policies used to test the runner without a checkpoint.

`run_policy` builds one batched env (`cramp.envs.make_env`) holding every instance of the set
(batched inference), plays each env's first episode to the end, and turns it into an
`EpisodeRecord`. A *policy* is either a TensorDict module writing ``("agents", "action")`` (the
greedy module of a checkpoint) or a plain callable ``td -> int64[B, A]``. A `PolicyProvider`
builds a policy per agent count, together with the env transforms it needs (InitTracker and the
recurrent-state primer for the CRAMP network), which is how a checkpoint loader plugs in.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from cramp.contracts import GROUP
from cramp.envs import EnvConfig
from cramp.evaluation.config import BASELINE_POLICIES
from cramp.evaluation.metrics import EpisodeRecord, episode_metrics, make_record
from cramp.evaluation.protocol import InstanceSet
from cramp.policy.decoding import Execution
from cramp.policy.rollout import Policy, episode_env, run_episodes
from cramp.policy.threads import torch_threads

__all__ = [
    "BASELINE_POLICIES",
    "PolicyProvider",
    "baseline_provider",
    "goal_greedy_policy",
    "random_policy",
    "run_policy",
    "run_policy_on_set",
    "stay_policy",
]



def stay_policy(td: TensorDictBase) -> torch.Tensor:
    """Every agent stays (action 0): the trivial baseline, successful only when all start on
    their goals."""
    mask = td.get((GROUP, "action_mask"))
    return torch.zeros(mask.shape[:-1], dtype=torch.int64)


def random_policy(seed: int = 0) -> Policy:
    """Uniformly random actions among those ``("agents", "action_mask")`` allows."""
    generator = torch.Generator().manual_seed(int(seed))

    def act(td: TensorDictBase) -> torch.Tensor:
        mask = td.get((GROUP, "action_mask")).to(torch.float32)
        flat = mask.reshape(-1, mask.shape[-1])
        return torch.multinomial(flat, 1, generator=generator).reshape(mask.shape[:-1])

    return act


# Action that shrinks the row / column distance, by sign of (goal - position): index 0 is the
# sign -1 (goal above / left), index 2 the sign +1.
_ROW_ACTION = torch.tensor([1, 0, 2])
_COL_ACTION = torch.tensor([3, 0, 4])


def goal_greedy_policy(td: TensorDictBase) -> torch.Tensor:
    """Step toward the goal along the axis with the larger remaining distance, else along the
    other one, if the action mask allows it; otherwise stay. Ignores obstacles beyond the next
    cell, so it solves open maps and gets stuck behind walls: a sanity baseline."""
    position = td.get((GROUP, "position"))
    goal = td.get((GROUP, "goal"))
    mask = td.get((GROUP, "action_mask"))
    delta = goal - position
    row_action = _ROW_ACTION[torch.sign(delta[..., 0]) + 1]
    col_action = _COL_ACTION[torch.sign(delta[..., 1]) + 1]
    rows_first = delta[..., 0].abs() >= delta[..., 1].abs()
    first = torch.where(rows_first, row_action, col_action)
    second = torch.where(rows_first, col_action, row_action)
    first_ok = mask.gather(-1, first.unsqueeze(-1)).squeeze(-1) & (first != 0)
    second_ok = mask.gather(-1, second.unsqueeze(-1)).squeeze(-1) & (second != 0)
    return torch.where(first_ok, first, torch.where(second_ok, second, torch.zeros_like(first)))


@dataclass
class PolicyProvider:
    """A decentralised planner for evaluation: ``build(num_agents)`` returns ``(policy,
    transform)``, where ``transform`` (or None) is appended to the env before the episodes.

    ``env_config`` holds the rules the policy was trained with (observation size, neighbour
    count); the protocol fields (``max_steps``, ``collision_system``) are overridden per set.
    ``execution`` is how a learned policy acts (None for the baselines); with a shield, the
    episodes run through CS-PIBT (`cramp.policy.rollout.shield_for`).
    """

    name: str
    build: Callable[[int], tuple[Policy, Transform | None]]
    env_config: EnvConfig | None = None
    execution: Execution | None = None


def baseline_provider(name: str, seed: int = 0) -> PolicyProvider:
    """A `PolicyProvider` for one of `BASELINE_POLICIES`."""
    if name == "stay":
        return PolicyProvider("stay", lambda num_agents: (stay_policy, None))
    if name == "random":
        return PolicyProvider("random", lambda num_agents: (random_policy(seed), None))
    if name == "greedy":
        return PolicyProvider("greedy", lambda num_agents: (goal_greedy_policy, None))
    raise ValueError(f"unknown baseline policy {name!r}; choose one of {BASELINE_POLICIES}")


@torch.no_grad()
def run_policy(
    policy: Policy,
    instances: Sequence[Any],
    collision_system: str,
    max_steps: int,
    *,
    transform: Transform | None = None,
    env_config: EnvConfig | None = None,
    device: str | torch.device = "cpu",
    progress: Callable[[int], None] | None = None,
    shield: bool = False,
    swap: bool = False,
) -> list[dict[str, Any]]:
    """Play ``policy`` on every instance at once (one env per instance) for at most
    ``max_steps`` steps under ``collision_system``; return one dict per instance.

    Each dict holds the `episode_metrics` of the instance plus ``paths`` (``int64[T+1, A, 2]``,
    the executed positions) and ``runtime_s`` (the set's wall time divided by its size). The
    episodes are `cramp.policy.rollout.run_episodes`, the loop the held-out evaluation of
    training also runs, so both count the same way: a TensorDict-module policy is run only on
    the envs still in their first episode, a plain callable on the whole batch every step
    (``int64[B, A]``; finished envs' actions are ignored). With ``shield`` the actions go
    through the CS-PIBT shield first (with PIBT's swap technique when ``swap``). ``progress``
    is called with 1 after every joint step (and with the remainder up to ``max_steps`` when
    all ended early).
    """
    instances = list(instances)
    if not instances:
        raise ValueError("run_policy needs at least one instance")
    began = time.perf_counter()
    env = episode_env(
        instances, env_config, collision_system, int(max_steps), transform=transform,
        device=device,
    )
    steps_run = 0

    def on_step() -> None:
        nonlocal steps_run
        steps_run += 1
        if progress is not None:
            progress(1)

    episodes = run_episodes(env, policy, int(max_steps), shield=shield, swap=swap,
                            on_step=on_step)
    if progress is not None and steps_run < max_steps:
        progress(int(max_steps) - steps_run)
    per_instance_s = (time.perf_counter() - began) / len(instances)
    results = []
    for b, instance in enumerate(instances):
        paths = episodes.paths[: int(episodes.steps[b]) + 1, b].copy()
        metrics = episode_metrics(
            paths, instance.goals, int(max_steps),
            collisions=episodes.collisions[b], non_stay_actions=int(episodes.moves[b]),
        )
        metrics.update(paths=paths, runtime_s=per_instance_s)
        results.append(metrics)
    return results


def run_policy_on_set(
    provider: PolicyProvider,
    instance_set: InstanceSet,
    *,
    device: str | torch.device = "cpu",
    progress: Callable[[int], None] | None = None,
    threads: int | None = None,
) -> list[EpisodeRecord]:
    """`run_policy` on every instance of ``instance_set`` under its protocol, as records.

    ``threads``: torch threads while the set plays (default 1, or ``CRAMP_TORCH_THREADS``;
    :mod:`cramp.policy.threads`), restored afterwards. A checkpoint's acting policy runs as
    the fast plain-tensor module (`cramp.policy.fast`), with the same actions."""
    with torch_threads(threads):
        policy, transform = provider.build(instance_set.num_agents)
        execution = provider.execution
        results = run_policy(
            policy,
            instance_set.instances,
            instance_set.collision_system,
            instance_set.max_steps,
            transform=transform,
            env_config=provider.env_config,
            device=device,
            progress=progress,
            shield=execution is not None and execution.shielded,
            swap=execution is not None and execution.swap,
        )
    return [
        make_record(instance_set, index, provider.name, result)
        for index, result in enumerate(results)
    ]
