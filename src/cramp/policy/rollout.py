"""Episodes of a policy in a batched env: the loop every user of a policy shares.

Held-out evaluation during training, ``cramp.solve(planner="policy")``, ``python -m
cramp.evaluate`` and rendering all play episodes with :func:`run_episodes`. Each env plays
exactly one episode (the first): it ends when all agents are on their goals (success, makespan
= steps taken) or at ``max_steps`` (failure). Later auto-reset episodes are ignored, so a fixed
instance set gives one result per instance.

With a shield (:class:`cramp.experts.shield.PIBTShield`) the policy's ranking of the five
actions, ``("agents", "action_order")`` (:mod:`cramp.policy.decoding`), goes through CS-PIBT
before the env executes it; the env then counts no collisions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, ExplorationType, Transform, TransformedEnv, set_exploration_type

from cramp.contracts import ACTION, GROUP
from cramp.envs import EnvConfig, make_env
from cramp.experts.shield import PIBTShield
from cramp.policy.decoding import ACTION_ORDER
from cramp.policy.fast import fast_policy

__all__ = [
    "EpisodeResults",
    "Policy",
    "act",
    "act_on_live",
    "episode_env",
    "greedy_episodes",
    "run_episodes",
    "shield_for",
]

POSITION = (GROUP, "position")
GOAL = (GROUP, "goal")

Policy = Callable[[TensorDictBase], Any]
"""A TensorDict module writing ``("agents", "action")`` or a callable ``td -> int64[B, A]``."""


@dataclass
class EpisodeResults:
    """Per-env outcome of one greedy episode, each array indexed by env (``[B]`` or ``[B, ...]``).

    ``paths`` is ``int64[T+1, B, A, 2]`` (positions after each step; rows after an env's episode
    ended repeat its final positions). ``collisions`` counts agent/obstacle/bounds collisions.
    """

    success: np.ndarray
    steps: np.ndarray
    collisions: np.ndarray
    moves: np.ndarray
    paths: np.ndarray

    def summary(self) -> dict[str, float]:
        """Success rate, mean makespan over successes (and over all, failures at the cap),
        mean collisions by type, mean moves."""
        ok = self.success
        out = {
            "success_rate": float(ok.mean()),
            "makespan_all": float(self.steps.mean()),
            "makespan_success": float(self.steps[ok].mean()) if ok.any() else float("nan"),
            "collisions_agent": float(self.collisions[:, 0].mean()),
            "collisions_obstacle": float(self.collisions[:, 1].mean()),
            "collisions_bounds": float(self.collisions[:, 2].mean()),
            "collisions_total": float(self.collisions.sum(axis=1).mean()),
            "total_moves": float(self.moves.mean()),
        }
        return out


def act(policy: Policy, td: TensorDictBase) -> TensorDictBase:
    """``td`` with ``("agents", "action")`` set by ``policy``: a module's output tensordict, or
    the int64 actions a plain callable returned."""
    out = policy(td)
    if isinstance(out, TensorDictBase):
        if ACTION not in out.keys(include_nested=True):
            raise TypeError("a policy module must write ('agents', 'action') into the tensordict")
        return out
    if not isinstance(out, torch.Tensor):
        raise TypeError(
            "a policy must return int64[B, A] actions or a tensordict holding "
            f"('agents', 'action'), got {type(out).__name__}"
        )
    td.set(ACTION, out.to(torch.int64))
    return td


def act_on_live(policy: Policy, td: TensorDictBase, live: np.ndarray) -> TensorDictBase:
    """`act` on the envs in ``live`` (bool ``[B]``) only, for TensorDict-module policies (the
    network); the others get zeros in every key the policy writes (stay actions; their recurrent
    state is reset with their next episode). Plain callables always get the whole batch.

    Greedy episodes end at different steps while the batch keeps its size: a set with one slow
    instance would otherwise pay the network's forward pass, nearly all of the cost, for every
    finished env until the last one ends. The network treats envs independently (per-agent
    encoder and LSTM, graph edges only inside an env), so the live envs' outputs are unchanged.
    """
    live_step = getattr(policy, "act_on_live", None)
    if live_step is not None:
        # The fast acting module (cramp.policy.fast) subsets only the tensors it reads.
        return live_step(td, live)
    if live.all() or not isinstance(policy, TensorDictModuleBase):
        # Plain callables (baselines, scripted test policies) keep the documented contract:
        # they are called with the whole batch and return int64[B, A].
        return act(policy, td)
    index = torch.as_tensor(np.flatnonzero(live), device=td.device)
    sub = act(policy, td[index])
    before = set(td.keys(include_nested=True, leaves_only=True))
    for key in sub.keys(include_nested=True, leaves_only=True):
        value = sub.get(key)
        if key in before and key != ACTION:
            full = td.get(key).clone()  # inputs (and anything rewritten): keep the other rows
        else:
            full = torch.zeros((td.batch_size[0], *value.shape[1:]), dtype=value.dtype,
                               device=value.device)
        full[index] = value
        td.set(key, full)
    return td


def episode_env(
    instances: Sequence[Any],
    env_config: EnvConfig | None,
    collision_system: str,
    max_steps: int,
    *,
    transform: Transform | None = None,
    device: str | torch.device = "cpu",
) -> EnvBase:
    """One env per instance under the given protocol, with ``transform`` (a policy's
    InitTracker and recurrent-state primer) appended. Blocking labels are a training target,
    not a policy input, so they are off (their cost is skipped; observations are unchanged),
    and with them the blocking penalty of the reward (rewards do not steer a trained policy)."""
    env: EnvBase = make_env(
        instances=list(instances),
        config=env_config,
        device=device,
        max_steps=int(max_steps),
        collision_system=collision_system,
        blocking="off",
        reward={"blocking_enabled": False},
    )
    if transform is not None:
        env = TransformedEnv(env, transform)
    return env


def shield_for(env: EnvBase, swap: bool = False) -> PIBTShield:
    """A CS-PIBT shield over the maps of ``env`` (a `cramp.envs.CrampEnv`, possibly wrapped in
    transforms), under the env's own collision system, with PIBT's swap technique when
    ``swap``. The env must have been reset (its maps are loaded then). The shield is
    deterministic: it draws no random numbers."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    world = base.world
    return PIBTShield(
        world.obstacles, world.heights, world.widths,
        collision_system=world.config.collision_system, swap=swap,
    )


def _shielded(shield: PIBTShield, td: TensorDictBase, live: np.ndarray, first: bool) -> None:
    """Replace ``td``'s actions by the shield's for the live envs."""
    if ACTION_ORDER not in td.keys(include_nested=True):
        raise TypeError(
            "a shield ('pibt', 'pibt_swap') needs a policy that ranks all five actions "
            "(writes ('agents', 'action_order')): run the network through "
            "cramp.policy.acting_policy"
        )
    positions = td.get(POSITION).cpu().numpy()
    goals = td.get(GOAL).cpu().numpy()
    if first:
        shield.reset(positions, goals)
    order = td.get(ACTION_ORDER).cpu().numpy().astype(np.int64, copy=False)
    actions = shield.step(positions, goals, order, envs=live)
    td.set(ACTION, torch.as_tensor(actions, device=td.device))


@torch.no_grad()
def run_episodes(
    env: EnvBase,
    policy: Policy,
    max_steps: int,
    *,
    shield: bool = False,
    swap: bool = False,
    on_step: Callable[[], None] | None = None,
) -> EpisodeResults:
    """Run ``policy`` until every env finished its first episode or ``max_steps`` steps
    passed; with ``shield`` the CS-PIBT shield (`shield_for`, with PIBT's swap technique when
    ``swap``) makes each joint action collision-free first;
    ``on_step`` is called after every joint step. Exploration is ``DETERMINISTIC``: a policy
    samples only if its decoding does (:class:`cramp.policy.decoding.ActionDecoder`).

    A policy made by :func:`cramp.policy.acting_policy` runs as the equivalent plain-tensor
    module (:func:`cramp.policy.fast.fast_policy`: same actions, a fraction of the time)."""
    policy = fast_policy(policy)
    num_envs = env.batch_size[0]
    td = env.reset()
    guard = shield_for(env, swap=swap) if shield else None
    start = td.get(POSITION).cpu().numpy()
    num_agents = start.shape[1]
    finished = np.zeros(num_envs, dtype=bool)
    success = np.zeros(num_envs, dtype=bool)
    steps = np.full(num_envs, max_steps, dtype=np.int64)
    collisions = np.zeros((num_envs, 3), dtype=np.int64)
    moves = np.zeros(num_envs, dtype=np.int64)
    frames = [start]
    last = start.copy()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(max_steps):
            td = act_on_live(policy, td, ~finished)
            if guard is not None:
                _shielded(guard, td, ~finished, first=step == 0)
            td, root = env.step_and_maybe_reset(td)
            nxt = td.get("next")
            done = nxt.get("done").reshape(num_envs).cpu().numpy()
            terminated = nxt.get("terminated").reshape(num_envs).cpu().numpy()
            positions = nxt.get(POSITION).cpu().numpy()
            live = ~finished
            last[live] = positions[live]
            frames.append(last.copy())
            ending = live & done
            if ending.any():
                success[ending] = terminated[ending]
                steps[ending] = nxt.get("step_count").reshape(num_envs).cpu().numpy()[ending]
                collisions[ending] = nxt.get("episode_collisions").cpu().numpy()[ending]
                moves[ending] = nxt.get("episode_moves").reshape(num_envs).cpu().numpy()[ending]
                finished |= ending
            if on_step is not None:
                on_step()
            if finished.all():
                break
            td = root
    paths = np.stack(frames).astype(np.int64).reshape(len(frames), num_envs, num_agents, 2)
    return EpisodeResults(success, steps, collisions, moves, paths)


def greedy_episodes(
    env: EnvBase,
    policy: Policy,
    max_steps: int,
    *,
    on_step: Callable[[], None] | None = None,
) -> EpisodeResults:
    """`run_episodes` without a shield: the held-out evaluation of training (a greedy module)."""
    return run_episodes(env, policy, max_steps, on_step=on_step)
