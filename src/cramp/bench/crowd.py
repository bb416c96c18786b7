"""``python -m cramp.bench crowd``: how often the crowd-aware reward R_n (Paper III-E) fires.

For each agent count and obstacle density, ``--episodes`` random instances
(`cramp.instances.random_instance`, seeded by ``--seed``, agents, density and the episode
index: none of the benchmark sets' seeds) are played for at most ``--steps`` steps under the
``priority`` rule, by uniformly random valid actions (``--policy random``: the env's
``("agents", "action_mask")``) or by the shipped policy (``--policy shipped``,
``load_policy(None, A)``, ``--decode greedy`` or ``sample``). Each env plays its first
episode; the positions of every step are recorded.

The crowd densities are then recomputed from the recorded positions and the maps in one pass
over the steps, for every window of ``--windows``, with `cramp.envs.crowd.crowd_density` (the
env's own function), and R_n for every ``--zeta-base`` with `crowd_zeta` / `crowd_reward`. The
episodes are therefore played once for the whole sweep: R_n is not an input of either policy, so
the paths do not depend on the crowd setting. For the env's own setting (window 5, zeta_base 0.7,
the paper's) the recomputed entering / leaving counts must equal the non-zero entries of the
env's ``("agents", "reward_terms", "crowd")`` on the same episodes, and the recomputed window-5
density its ``("agents", "crowd_density")``; the command raises when they differ.

Shares are of *agent-steps* (one agent, one step of a live episode), so an agent that stays or
is blocked counts in the denominator: R_n can only fire for an agent whose cell changed.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torchrl.envs import ExplorationType, set_exploration_type

from cramp.contracts import GROUP
from cramp.envs import EnvConfig
from cramp.envs.config import RewardConfig
from cramp.envs.crowd import crowd_density, crowd_reward, crowd_zeta, window_free_cells
from cramp.envs.observe import pad_world
from cramp.evaluation.policies import random_policy
from cramp.instances import random_instance
from cramp.models import policy_transforms
from cramp.policy import DECODES, Execution, acting_policy, episode_env, load_policy
from cramp.policy.rollout import act_on_live

__all__ = [
    "PAPER_CROWD",
    "CrowdCounts",
    "Measurement",
    "Recording",
    "bench_instances",
    "crowd_counts",
    "main",
    "measure",
    "record_episodes",
]

POSITION = (GROUP, "position")
DENSITY = (GROUP, "crowd_density")
CROWD_TERM = (GROUP, "reward_terms", "crowd")
POLICIES = ("random", "shipped")


@dataclass
class Recording:
    """The first episode of every env: ``grids bool[B, H, W]``, ``paths int64[T+1, B, A, 2]``
    (rows after an env's episode ended repeat its final positions), ``lengths int64[B]`` (steps
    of each episode), ``success bool[B]``, and the env's own ``crowd_term float32[T, B, A]`` /
    ``density float32[T+1, B, A]`` (zero / frozen after an episode ended); ``reward`` is the
    env's reward config (the setting the env's crowd term was computed with)."""

    grids: np.ndarray
    paths: np.ndarray
    lengths: np.ndarray
    success: np.ndarray
    crowd_term: np.ndarray
    density: np.ndarray
    reward: RewardConfig

    def live(self) -> np.ndarray:
        """``bool[T, B, A]``: step t of env b belongs to its first episode."""
        steps = self.paths.shape[0] - 1
        alive = np.arange(steps)[:, None] < self.lengths[None, :]
        return np.broadcast_to(alive[:, :, None], (steps, *self.paths.shape[1:3]))


@dataclass
class CrowdCounts:
    """R_n over a set of episodes for one crowd window and one zeta_base: ``zeta`` (per env,
    all equal for one map size, density and agent count), agent-step counts, the window
    densities after each live step, and where R_n fires: ``free_at_fires`` / ``free_at_all``
    sum the free on-map cells of the window around the agent's cell after the step over the
    firing / all agent-steps (divide by ``fires`` / ``agent_steps`` for the means)."""

    window: int
    zeta_base: float
    zeta: np.ndarray
    agent_steps: int
    moves: int
    entering: int
    leaving: int
    crowded: int
    mean_density: float
    max_density: float
    free_at_fires: int
    free_at_all: int

    @property
    def fires(self) -> int:
        return self.entering + self.leaving

    def share(self, count: int) -> float:
        """``count`` as a share of the agent-steps."""
        return count / self.agent_steps if self.agent_steps else 0.0


@dataclass
class Measurement:
    """`measure`'s result: the recording, one `CrowdCounts` per requested (window, zeta_base),
    and at the env's own setting the recomputed counts (``entering`` / ``leaving``) beside the
    env's reward_terms/crowd (``env_entering`` / ``env_leaving``, equal by the check)."""

    recording: Recording
    counts: dict[tuple[int, float], CrowdCounts]
    entering: int
    leaving: int
    env_entering: int
    env_leaving: int
    wall_s: float


def bench_instances(size: int, density: float, agents: int, episodes: int, seed: int) -> list:
    """``episodes`` random instances; episode e uses ``default_rng(seed + 10_000 * agents +
    100 * round(100 * density) + e)`` (distinct for every cell while ``episodes <= 100``)."""
    if episodes > 100:
        raise ValueError("at most 100 episodes per (agents, density)")
    base = int(seed) + 10_000 * int(agents) + 100 * int(round(100 * float(density)))
    return [
        random_instance(size, density, agents, rng=np.random.default_rng(base + e))
        for e in range(episodes)
    ]


PAPER_CROWD = (RewardConfig().crowd_window, RewardConfig().zeta_base)
"""The paper's (window, zeta_base): 5 and 0.7 (zeta_max 1.0)."""


def _crowd_reward_config(reward: RewardConfig, env_crowd: tuple[int, float]) -> RewardConfig:
    """``reward`` with the crowd term on at ``env_crowd = (window, zeta_base)``, the paper's
    magnitude and zeta_max."""
    paper = RewardConfig()
    window, zeta_base = env_crowd
    return dataclasses.replace(
        reward, crowd=paper.crowd, crowd_window=int(window), zeta_base=float(zeta_base),
        zeta_max=paper.zeta_max, crowd_enabled=True,
    )


@torch.no_grad()
def record_episodes(
    instances: Sequence[Any],
    policy: str,
    steps: int,
    *,
    decode: str = "greedy",
    seed: int = 0,
    env_crowd: tuple[int, float] = PAPER_CROWD,
) -> Recording:
    """Play the first episode of one env per instance (all with the same agent count) for at
    most ``steps`` steps under the ``priority`` rule and record it (see `Recording`); the env
    computes its crowd term at ``env_crowd = (window, zeta_base)``."""
    instances = list(instances)
    num_agents = int(instances[0].num_agents)
    if policy == "random":
        config = EnvConfig()
        actor: Any = random_policy(seed)
        transform = None
    elif policy == "shipped":
        stored, modules = load_policy(None, num_agents)
        config = stored.env
        actor = acting_policy(modules, Execution(decode=decode, seed=seed), stored.env.fov)
        transform = policy_transforms(stored.model, num_agents)
    else:
        raise ValueError(f"unknown policy {policy!r}; choose one of {POLICIES}")
    config = config.replace(reward=_crowd_reward_config(config.reward, env_crowd))
    env = episode_env(instances, config, "priority", int(steps), transform=transform)
    num_envs = len(instances)
    td = env.reset()
    paths = np.zeros((steps + 1, num_envs, num_agents, 2), dtype=np.int64)
    crowd_term = np.zeros((steps, num_envs, num_agents), dtype=np.float32)
    density = np.zeros((steps + 1, num_envs, num_agents), dtype=np.float32)
    paths[0] = td.get(POSITION).cpu().numpy()
    density[0] = td.get(DENSITY).cpu().numpy()[..., 0]
    lengths = np.full(num_envs, steps, dtype=np.int64)
    success = np.zeros(num_envs, dtype=bool)
    finished = np.zeros(num_envs, dtype=bool)
    played = steps
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for t in range(steps):
            td = act_on_live(actor, td, ~finished)
            td, root = env.step_and_maybe_reset(td)
            nxt = td.get("next")
            live = ~finished
            paths[t + 1] = np.where(live[:, None, None], nxt.get(POSITION).cpu().numpy(),
                                    paths[t])
            density[t + 1] = np.where(live[:, None], nxt.get(DENSITY).cpu().numpy()[..., 0],
                                      density[t])
            crowd_term[t][live] = nxt.get(CROWD_TERM).cpu().numpy()[live, :, 0]
            done = nxt.get("done").reshape(num_envs).cpu().numpy()
            ending = live & done
            lengths[ending] = t + 1
            success[ending] = nxt.get("terminated").reshape(num_envs).cpu().numpy()[ending]
            finished |= ending
            if finished.all():
                played = t + 1
                break
            td = root
    env.close()
    grids = np.stack([np.asarray(instance.grid, dtype=bool) for instance in instances])
    return Recording(
        grids, paths[: played + 1], lengths, success, crowd_term[:played],
        density[: played + 1], config.reward,
    )


def _densities(recording: Recording, windows: Sequence[int]) -> dict[int, np.ndarray]:
    """Crowd density ``float64[T+1, B, A]`` of every recorded state for every window, in one
    pass over the states (`crowd.crowd_density` on the padded maps of `observe.pad_world`)."""
    grids = recording.grids
    num_envs, height, width = grids.shape
    heights = np.full(num_envs, height, dtype=np.int64)
    widths = np.full(num_envs, width, dtype=np.int64)
    margin = max(windows)
    out = {w: np.empty(recording.paths.shape[:3], dtype=np.float64) for w in windows}
    for t, positions in enumerate(recording.paths):
        walls, occupancy = pad_world(grids, heights, widths, positions, margin)
        for w in windows:
            out[w][t] = crowd_density(walls, occupancy, margin, positions, w)
    return out


def crowd_counts(
    recording: Recording,
    windows: Sequence[int],
    zeta_bases: Sequence[float],
    zeta_max: float = 1.0,
    densities: dict[int, np.ndarray] | None = None,
) -> dict[tuple[int, float], CrowdCounts]:
    """R_n recomputed from ``recording`` for every (window, zeta_base): entering, leaving and
    crowded (density >= zeta after the step) agent-steps, and the density after each step.
    ``densities``: those of `_densities` for ``windows`` when already at hand."""
    windows = sorted({int(w) for w in windows})
    if densities is None:
        densities = _densities(recording, windows)
    paths = recording.paths
    steps, num_envs, num_agents = paths.shape[0] - 1, paths.shape[1], paths.shape[2]
    live = recording.live()
    moved = (paths[1:] != paths[:-1]).any(axis=-1) & live
    grids = recording.grids
    free_cells = grids[0].size - np.count_nonzero(grids.reshape(num_envs, -1), axis=1)
    agent_steps = int(live.sum())
    width = grids.shape[2]
    margin = max(windows)
    walls, _ = pad_world(grids, np.full(num_envs, grids.shape[1]), np.full(num_envs, width),
                         paths[0], margin)
    # Cell index r*W + c of each agent after each step, for the free-cell tables.
    cell_after = paths[1:, :, :, 0] * width + paths[1:, :, :, 1]
    env_index = np.arange(num_envs)[None, :, None]
    out: dict[tuple[int, float], CrowdCounts] = {}
    for w in windows:
        window_free = window_free_cells(walls, margin, w)[env_index, cell_after]
        free_at_all = int(window_free[live].sum())
        before = densities[w][:-1].reshape(steps * num_envs, num_agents)
        after = densities[w][1:].reshape(steps * num_envs, num_agents)
        seen = densities[w][1:][live]
        mean_density = float(seen.mean()) if seen.size else 0.0
        max_density = float(seen.max()) if seen.size else 0.0
        flat_moved = moved.reshape(steps * num_envs, num_agents)
        for zeta_base in zeta_bases:
            zeta = crowd_zeta(num_agents, free_cells, float(zeta_base), float(zeta_max))
            per_state = np.tile(zeta, steps)
            reward = crowd_reward(before, after, flat_moved, per_state, 1.0)
            reward = reward.reshape(steps, num_envs, num_agents)
            crowded = (after.reshape(steps, num_envs, num_agents) >= zeta[None, :, None]) & live
            out[(w, float(zeta_base))] = CrowdCounts(
                window=w, zeta_base=float(zeta_base), zeta=zeta, agent_steps=agent_steps,
                moves=int(moved.sum()), entering=int((reward < 0).sum()),
                leaving=int((reward > 0).sum()), crowded=int(crowded.sum()),
                mean_density=mean_density, max_density=max_density,
                free_at_fires=int(window_free[reward != 0].sum()), free_at_all=free_at_all,
            )
    return out


def measure(
    instances: Sequence[Any],
    policy: str,
    steps: int,
    windows: Sequence[int],
    zeta_bases: Sequence[float],
    *,
    decode: str = "greedy",
    seed: int = 0,
    env_crowd: tuple[int, float] = PAPER_CROWD,
) -> Measurement:
    """Record the episodes (`record_episodes`), recompute R_n for every (window, zeta_base)
    (`crowd_counts`) and check the recomputation against the env at the env's own setting:
    entering / leaving counts equal to the env's negative / positive crowd terms, and the
    density equal to the env's. Raises ``AssertionError`` when they differ. ``env_crowd``
    (window, zeta_base) is the env's setting: the paper's unless a test wants another."""
    began = time.perf_counter()
    recording = record_episodes(instances, policy, steps, decode=decode, seed=seed,
                                env_crowd=env_crowd)
    reward = recording.reward
    own = (int(reward.crowd_window), float(reward.zeta_base))
    all_windows = sorted({*map(int, windows), own[0]})
    densities = _densities(recording, all_windows)
    counts = crowd_counts(recording, all_windows, sorted({*map(float, zeta_bases), own[1]}),
                          reward.zeta_max, densities)
    live = recording.live()
    term = recording.crowd_term
    env_entering = int(((term < 0) & live).sum())
    env_leaving = int(((term > 0) & live).sum())
    mine = counts[own]
    if (mine.entering, mine.leaving) != (env_entering, env_leaving):
        raise AssertionError(
            f"recomputed R_n (entering {mine.entering}, leaving {mine.leaving}) differs from "
            f"the env's reward_terms/crowd (entering {env_entering}, leaving {env_leaving})"
        )
    if not np.allclose(densities[own[0]], recording.density, rtol=0.0, atol=1e-6):
        raise AssertionError("recomputed crowd density differs from the env's crowd_density")
    wanted = {(int(w), float(z)) for w in windows for z in zeta_bases}
    kept = {key: value for key, value in counts.items() if key in wanted}
    return Measurement(recording, kept, mine.entering, mine.leaving, env_entering, env_leaving,
                       time.perf_counter() - began)


def _pct(count: int, total: int) -> str:
    """``count / total`` in percent: ``0`` only for no event at all, ``<0.01`` for a few."""
    if count == 0:
        return "0"
    share = 100 * count / total
    return "<0.01" if share < 0.005 else f"{share:.2f}"


def _tables(
    cells: dict[tuple[int, float], Measurement],
    windows: Sequence[int],
    zeta_bases: Sequence[float],
) -> list[str]:
    lines = [
        f"Episodes and the env check (window {PAPER_CROWD[0]}, zeta_base {PAPER_CROWD[1]}: "
        "the env's own R_n):",
        "",
        "| agents | density | episodes | success % | mean steps | agent-steps | moving % | "
        "env R_n non-zero (-/+) | recomputed (-/+) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (agents, density), cell in cells.items():
        rec = cell.recording
        some = next(iter(cell.counts.values()))
        lines.append(
            f"| {agents} | {density:g} | {len(rec.lengths)} | {100 * rec.success.mean():.0f} | "
            f"{rec.lengths.mean():.1f} | {some.agent_steps} | "
            f"{_pct(some.moves, some.agent_steps)} | {cell.env_entering}/{cell.env_leaving} | "
            f"{cell.entering}/{cell.leaving} |"
        )
    lines += [
        "",
        "Effective zeta = min(1, zeta_base + A / (F - A)) per zeta_base:",
        "",
        "| agents | density | " + " | ".join(f"zeta_base {z:g}" for z in zeta_bases) + " |",
        "|---|---|" + "---|" * len(zeta_bases),
    ]
    for (agents, density), cell in cells.items():
        zetas = [float(cell.counts[(windows[0], float(z))].zeta.mean()) for z in zeta_bases]
        lines.append(f"| {agents} | {density:g} | " + " | ".join(f"{z:.3f}" for z in zetas)
                     + " |")
    for w in windows:
        lines += [
            "",
            f"Window {w}x{w}: % of agent-steps where R_n fires, total (entering - / leaving +):",
            "",
            "| agents | density | mean density | max density | "
            + " | ".join(f"zeta_base {z:g}" for z in zeta_bases) + " |",
            "|---|---|---|---|" + "---|" * len(zeta_bases),
        ]
        for (agents, density), cell in cells.items():
            first = cell.counts[(w, float(zeta_bases[0]))]
            row = [str(agents), f"{density:g}", f"{first.mean_density:.3f}",
                   f"{first.max_density:.3f}"]
            for z in zeta_bases:
                c = cell.counts[(w, float(z))]
                row.append(f"{_pct(c.fires, c.agent_steps)} ({_pct(c.entering, c.agent_steps)} "
                           f"/ {_pct(c.leaving, c.agent_steps)})")
            lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "% of agent-steps that end in a zeta-crowded window (density >= zeta), per window:",
        "",
        "| agents | density | window | " + " | ".join(f"zeta_base {z:g}" for z in zeta_bases)
        + " |",
        "|---|---|---|" + "---|" * len(zeta_bases),
    ]
    for (agents, density), cell in cells.items():
        for w in windows:
            shares = [cell.counts[(w, float(z))] for z in zeta_bases]
            lines.append(f"| {agents} | {density:g} | {w} | "
                         + " | ".join(_pct(c.crowded, c.agent_steps) for c in shares) + " |")
    lines += [
        "",
        "Where R_n fires, all cells pooled: mean free on-map cells of the window around the "
        "agent after the step, over all agent-steps and over the firing ones (fires):",
        "",
        "| window | cells of the window | all agent-steps | "
        + " | ".join(f"zeta_base {z:g}" for z in zeta_bases) + " |",
        "|---|---|---|" + "---|" * len(zeta_bases),
    ]
    for w in windows:
        pooled = [[cell.counts[(w, float(z))] for cell in cells.values()] for z in zeta_bases]
        every = pooled[0]
        free_all = sum(c.free_at_all for c in every) / max(1, sum(c.agent_steps for c in every))
        row = [str(w), str(w * w), f"{free_all:.1f}"]
        for counts in pooled:
            fires = sum(c.fires for c in counts)
            free = sum(c.free_at_fires for c in counts)
            row.append(f"{free / fires:.1f} ({fires})" if fires else "- (0)")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cramp.bench crowd", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", choices=POLICIES, default="random")
    parser.add_argument("--decode", choices=DECODES, default="greedy",
                        help="how the shipped policy decodes (--policy shipped)")
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 16, 32, 64])
    parser.add_argument("--densities", type=float, nargs="+", default=[0.1, 0.2, 0.3])
    parser.add_argument("--size", type=int, default=20)
    parser.add_argument("--steps", type=int, default=256)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--zeta-base", type=float, nargs="+", default=[0.0, 0.3, 0.5, 0.7, 1.0])
    parser.add_argument("--windows", type=int, nargs="+", default=[3, 5, 7])
    parser.add_argument("--seed", type=int, default=900_000,
                        help="instance seeds are seed + 10000*agents + 100*round(100*density) "
                             "+ episode; also seeds the random policy and the sampling")
    args = parser.parse_args(argv)
    bad = [w for w in args.windows if w < 1 or w % 2 == 0]
    if bad:
        parser.error(f"--windows must be odd integers >= 1, got {bad}")
    torch.set_num_threads(1)
    began = time.perf_counter()
    cells: dict[tuple[int, float], Measurement] = {}
    for agents in args.agents:
        for density in args.densities:
            instances = bench_instances(args.size, density, agents, args.episodes, args.seed)
            cells[(agents, density)] = measure(
                instances, args.policy, args.steps, args.windows, args.zeta_base,
                decode=args.decode, seed=args.seed,
            )
    policy = args.policy if args.policy == "random" else f"shipped ({args.decode})"
    command = "python -m cramp.bench crowd " + shlex.join(
        list(argv) if argv is not None else sys.argv[1:]
    )
    print(f"`{command.strip()}`: policy {policy}, {args.size}x{args.size} maps, priority rule, "
          f"at most {args.steps} steps, {time.perf_counter() - began:.0f} s. Check passed: "
          "the recomputed R_n equals the env's reward_terms/crowd on every cell.")
    print()
    print("\n".join(_tables(cells, args.windows, args.zeta_base)))
    return 0
