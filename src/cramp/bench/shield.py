"""``python -m cramp.bench shield``: the CS-PIBT shield's cost beside the policy step it guards.

For each agent count, one random instance (20x20 by default) is played by the shipped policy
(or ``--checkpoint``) for ``--steps`` steps through the shield, as ``cramp.solve(planner=
"policy", shield="pibt")`` plays it: one env, one torch thread. The time of the policy's
forward pass (trunk, logits, decoding) and of ``PIBTShield.step`` are taken separately on every
step; the table gives the medians and the shield's share of a policy step. ``--swap`` times
the shield with PIBT's swap technique (``shield="pibt_swap"``) as well, on the same states.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

import numpy as np
import torch

from cramp.contracts import ACTION, GROUP
from cramp.instances import random_instance
from cramp.models import policy_transforms
from cramp.policy import ACTION_ORDER, Execution, acting_policy, episode_env, load_policy
from cramp.policy.rollout import shield_for


def measure(checkpoint: str | None, size: int, density: float, agents: int, steps: int,
            seed: int, swap: bool = False) -> dict[str, float]:
    """Median per-step seconds of the policy forward pass and of the shield (with ``swap``,
    also of a swap shield on the same states; the plain shield's actions are executed)."""
    instance = random_instance(size, density, agents, np.random.default_rng(seed))
    stored, modules = load_policy(checkpoint, agents)
    env = episode_env([instance], stored.env, "priority", steps,
                      transform=policy_transforms(stored.model, agents))
    policy = acting_policy(modules, Execution(shield="pibt"), stored.env.fov)
    td = env.reset()
    shield = shield_for(env)
    swapper = shield_for(env, swap=True) if swap else None
    policy_s: list[float] = []
    shield_s: list[float] = []
    swap_s: list[float] = []
    with torch.no_grad():
        for step in range(steps):
            began = time.perf_counter()
            td = policy(td)
            policy_s.append(time.perf_counter() - began)
            positions = td.get((GROUP, "position")).numpy()
            goals = td.get((GROUP, "goal")).numpy()
            order = td.get(ACTION_ORDER).numpy()
            # With --swap the two shields take turns going first, so neither always finds
            # the state in a warm cache.
            timed = [(shield, shield_s), (swapper, swap_s)] if swapper is not None else [
                (shield, shield_s)]
            if step % 2:
                timed.reverse()
            for guard, times in timed:
                began = time.perf_counter()
                if step == 0:
                    guard.reset(positions, goals)
                proposed = guard.step(positions, goals, order)
                times.append(time.perf_counter() - began)
                if guard is shield:
                    actions = proposed
            td.set(ACTION, torch.as_tensor(actions))
            td, td_next = env.step_and_maybe_reset(td)
            td = td_next
    env.close()
    # The first step pays the shield's reset (distance maps) and numba's cache load.
    policy_med = statistics.median(policy_s[1:])
    shield_med = statistics.median(shield_s[1:])
    row = {"agents": agents, "policy_ms": policy_med * 1e3, "shield_ms": shield_med * 1e3,
           "share": shield_med / policy_med, "reset_ms": shield_s[0] * 1e3}
    if swap_s:
        row["swap_ms"] = statistics.median(swap_s[1:]) * 1e3
    return row


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cramp.bench shield", description=__doc__)
    parser.add_argument("--checkpoint", default=None, help="default: the shipped policy")
    parser.add_argument("--size", type=int, default=20)
    parser.add_argument("--density", type=float, default=0.2)
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 64])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--swap", action="store_true",
                        help="also time the shield with PIBT's swap technique")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    extra = " swap shield step (ms) |" if args.swap else ""
    print("| agents | policy step (ms) | shield step (ms) | shield / policy | first step "
          f"with reset (ms) |{extra}")
    print("|---|---|---|---|---|" + ("---|" if args.swap else ""))
    for agents in args.agents:
        row = measure(args.checkpoint, args.size, args.density, agents, args.steps, args.seed,
                      args.swap)
        swap_cell = f" {row['swap_ms']:.3f} |" if args.swap else ""
        print(f"| {agents} | {row['policy_ms']:.2f} | {row['shield_ms']:.3f} | "
              f"{100 * row['share']:.1f} % | {row['reset_ms']:.1f} |{swap_cell}")
    return 0
