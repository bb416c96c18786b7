"""DAgger rounds of imitation pretraining (Ross et al. 2011, "A Reduction of Imitation Learning
and Structured Prediction to No-Regret Online Learning"; paper III-C offline).

In a round the policy plays fresh random instances (:func:`dagger_actor` picks how it acts) and
the expert labels every state it reached (:func:`collect_corrections`); optionally the states
where it fell furthest behind the expert become new expert episodes (hard-state relabelling,
:func:`hard_state_demonstrations`). :func:`play_round`, :func:`relabel_round` and
:func:`recorded_round` do one round of the phase: play, label and record it under
``<run dir>/pretrain/`` (:mod:`cramp.training.pretrain_resume`), and rebuild its batches from
that record when a phase resumes.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import ExplorationType, set_exploration_type

from cramp.contracts import EXPERT_ACTION
from cramp.experts import demonstration
from cramp.experts.shield import PIBTShield
from cramp.instances import Instance, random_instance
from cramp.models import ModelConfig, keys
from cramp.objectives.imitation import STEP_VALID
from cramp.policy import ACTION_ORDER, Execution, acting_policy, shield_for
from cramp.training.collectors import derive_seed
from cramp.training.config_groups import TrainEnvConfig
from cramp.training.environment import make_training_env
from cramp.training.pretrain_data import (
    FORMAT,
    STEP_KEYS,
    DemonstrationSet,
    PretrainComponent,
    demonstration_set,
    fallback_labeller,
    load_demonstrations,
    planner_options,
    replay_demonstrations,
    save_demonstrations,
    usable,
)
from cramp.training.pretrain_resume import load_round, replay_round, round_path, save_round

__all__ = [
    "collect_corrections",
    "dagger_actor",
    "hard_state_demonstrations",
    "play_round",
    "recorded_round",
    "relabel_round",
    "round_component",
]


def _expert_first_actions(
    instances: Sequence[Any], positions: np.ndarray, planner: str, collision_system: str,
    time_limit: float, inflation: float, live: np.ndarray | None = None,
    fallback: str | None = None, counts: dict[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The expert's next joint action from each env's current configuration (``[B, A]``) and
    whether the expert answered (``[B]``; a failure or time-out leaves the row unlabelled).
    Where ``planner`` does not answer within ``time_limit``, ``fallback`` (e.g. LaCAM, which
    answers dense teams in milliseconds where ODrM* runs out of time) labels the state.
    ``counts`` (when given) is incremented per label source: the planner names, ``"on_goal"``
    (everyone on goal: stay) and ``"missing"``. Envs outside ``live`` (bool ``[B]``, default
    all) are not planned for and stay unanswered (and uncounted)."""
    labels = np.zeros(positions.shape[:2], dtype=np.int64)
    answered = np.zeros(positions.shape[0], dtype=bool)
    tally = counts if counts is not None else {}
    for b, instance in enumerate(instances):
        if live is not None and not live[b]:
            continue
        here = positions[b]
        if np.array_equal(here, np.asarray(instance.goals)):
            answered[b] = True  # everyone on goal: staying is the expert's action
            tally["on_goal"] = tally.get("on_goal", 0) + 1
            continue
        state = Instance(instance.grid, here, instance.goals)
        source = "missing"
        for expert in (planner, fallback):
            if expert is None:
                continue
            demo = demonstration(state, planner=expert, collision_system=collision_system,
                                 time_limit=time_limit, **planner_options(expert, inflation))
            if demo.ok and demo.num_steps > 0:
                labels[b] = demo.actions[0]
                answered[b] = True
                source = expert
                break
        tally[source] = tally.get(source, 0) + 1
    return labels, answered


def _shield_actions(guard: PIBTShield, td: TensorDictBase, live: np.ndarray,
                    first: bool) -> None:
    """The CS-PIBT shield's collision-free joint action in place of the decoded one (live envs
    only), as :func:`cramp.policy.run_episodes` executes a shielded policy."""
    positions = td.get(keys.agent_key("position")).cpu().numpy()
    goals = td.get(keys.agent_key("goal")).cpu().numpy()
    if first:
        guard.reset(positions, goals)
    order = td.get(ACTION_ORDER).cpu().numpy().astype(np.int64, copy=False)
    td.set(keys.ACTION, torch.as_tensor(guard.step(positions, goals, order, envs=live)))


def dagger_actor(modules: Any, pre: Any, model_cfg: ModelConfig, fov: int,
                 seed: int) -> Callable[[TensorDictBase], TensorDictBase]:
    """The policy that plays a DAgger round: the greedy module, or the network under the
    :class:`cramp.policy.Execution` of ``pre.dagger_decode`` / ``dagger_temperature`` /
    ``dagger_shield`` / ``dagger_swap`` / ``dagger_mask`` / ``dagger_guidance`` (seeded per
    round) when the round must visit the states of the execution that will be shipped. A
    shielded round needs the whole ranking, so it always goes through
    :func:`cramp.policy.acting_policy`."""
    default_mask = "valid" if model_cfg.greedy_valid_only else "none"
    mask = pre.dagger_mask or default_mask
    if (pre.dagger_decode == "greedy" and not pre.dagger_shield and mask == default_mask
            and not pre.dagger_guidance):
        return modules.greedy_policy
    shield = ("pibt_swap" if pre.dagger_swap else "pibt") if pre.dagger_shield else "none"
    execution = Execution(decode=pre.dagger_decode, temperature=float(pre.dagger_temperature),
                          mask=mask, shield=shield, seed=int(seed),
                          guidance=float(pre.dagger_guidance))
    return acting_policy(modules, execution, fov)


@torch.no_grad()
def collect_corrections(
    greedy_policy: Callable[[TensorDictBase], TensorDictBase],
    env_cfg: TrainEnvConfig,
    model_cfg: ModelConfig,
    num_episodes: int,
    seed: int,
    planner: str,
    time_limit: float,
    inflation: float,
    should_stop: Callable[[], bool] | None = None,
    fallback: str | None = None,
    counts: dict[str, int] | None = None,
    trace: dict[str, Any] | None = None,
    shield: bool = False,
    swap: bool = False,
) -> TensorDictBase:
    """One DAgger round (Ross et al. 2011): the greedy policy plays ``num_episodes`` fresh
    random instances (at most ``env_cfg.max_steps`` steps); at every step the expert plans from
    the configuration the policy reached and its next joint action becomes the label.
    ``should_stop`` is polled before every step: a round on a hard distribution (many agents,
    the expert near its time limit on every state) can take many minutes, and a signal or the
    phase's deadline must not wait for it; the steps labelled so far are returned.

    Behaviour cloning alone only ever sees the expert's own states; the states a slightly wrong
    policy drifts into (agents face to face, a follower that stopped) are where greedy episodes
    fail, and these rounds label exactly those. Returns an ``[E, T]`` batch like
    :func:`replay_demonstrations` (``step_valid`` marks steps before each episode's end that the
    expert answered; no ``("agents","return")``). ``fallback`` and ``counts``: see
    :func:`_expert_first_actions` (the labeller per state, and its labels by source).
    ``trace`` (when given) receives the round's ``instances``, the ``positions`` the policy
    reached before every step (int64 ``[E, T, A, 2]``), ``live`` (bool ``[E, T]``: the
    episode had not ended), for :func:`hard_state_demonstrations`, and the joint ``actions``
    executed (``[E, T, A]``, after the shield), which replay the round
    (:func:`cramp.training.pretrain_resume.replay_round`). ``greedy_policy`` may be
    any acting module (:func:`dagger_actor`); with ``shield`` it must rank all five actions
    (``("agents","action_order")``) and the CS-PIBT shield makes its joint action
    collision-free before the env steps, as a shielded policy is executed (with PIBT's swap
    technique when ``swap``).
    """
    rng = np.random.default_rng(seed)
    instances = [random_instance(env_cfg.size, env_cfg.density, env_cfg.num_agents, rng)
                 for _ in range(num_episodes)]
    env = make_training_env(env_cfg, model_cfg, num_episodes, seed=0, instances=instances)
    td = env.reset()
    guard = shield_for(env, swap=swap) if shield else None
    live = np.ones(num_episodes, dtype=bool)
    steps, labels, valid, executed = [], [], [], []
    visited, alive = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(env_cfg.max_steps):
            if step > 0 and should_stop is not None and should_stop():
                break
            positions = td.get(keys.agent_key("position")).cpu().numpy()
            visited.append(positions.copy())
            alive.append(live.copy())
            # Envs whose episode ended were auto-reset and replay their start: their steps are
            # not labelled (``valid``), so the expert, the round's main cost, skips them.
            label, answered = _expert_first_actions(
                instances, positions, planner, env_cfg.collision_system, time_limit, inflation,
                live, fallback, counts,
            )
            td = greedy_policy(td)
            if guard is not None:
                _shield_actions(guard, td, live, first=step == 0)
            stepped, td = env.step_and_maybe_reset(td)
            steps.append(stepped.select(*STEP_KEYS))
            executed.append(stepped.get(keys.ACTION).clone())
            labels.append(torch.as_tensor(label))
            valid.append(torch.as_tensor(live & answered))
            done = stepped.get(("next", "done")).reshape(-1).cpu().numpy()
            live &= ~done
            if not live.any():
                break
    env.close()
    if trace is not None:
        trace.update(instances=instances, positions=np.stack(visited, axis=1),
                     live=np.stack(alive, axis=1),
                     actions=torch.stack(executed, dim=1).cpu().numpy())
    batch: TensorDictBase = torch.stack(steps, dim=1)
    batch.set(EXPERT_ACTION, torch.stack(labels, dim=1))
    batch.set(STEP_VALID, torch.stack(valid, dim=1).unsqueeze(-1))
    return batch


def hard_state_demonstrations(
    trace: dict[str, Any],
    env_cfg: TrainEnvConfig,
    planner: str,
    every: int,
    threshold: int,
    time_limit: float,
    inflation: float,
) -> DemonstrationSet | None:
    """Expert episodes from the states where the policy fell furthest behind the expert.

    The relabelling of MAPF-GPT's delta data generation (Andreychuk et al., 2025), on a DAgger
    round's ``trace`` (:func:`collect_corrections`): every ``every`` steps of each episode the
    expert (``planner``, ``time_limit``) solves the state the policy reached; a window from
    ``t`` to ``t + every`` lost ``makespan(t + every) + every - makespan(t)`` steps against the
    expert (0 when the policy moved as well as the expert, ``every`` when it stalled). The
    start of each episode's worst window, when it lost more than ``threshold`` steps, becomes a
    new episode: that state and the expert's whole plan from it (the plan already computed, so
    its labels are exactly the expert's). Returns None when no episode had such a window.
    """
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    positions, live = trace["positions"], trace["live"]
    kept: list[tuple[Any, np.ndarray]] = []
    for e, instance in enumerate(trace["instances"]):
        checkpoints = [t for t in range(0, positions.shape[1], every) if live[e, t]]
        plans: dict[int, Any] = {}
        for t in checkpoints:
            state = Instance(instance.grid, positions[e, t], instance.goals)
            if np.array_equal(positions[e, t], np.asarray(instance.goals)):
                continue
            demo = demonstration(state, planner=planner,
                                 collision_system=env_cfg.collision_system,
                                 time_limit=time_limit, **planner_options(planner, inflation))
            if usable(demo, env_cfg.max_steps):
                plans[t] = (state, demo)
        worst, start = threshold, None
        for t in plans:
            if t + every in plans:
                lost = plans[t + every][1].num_steps + every - plans[t][1].num_steps
                if lost > worst:
                    worst, start = lost, t
        if start is not None:
            state, demo = plans[start]
            kept.append((state, demo.actions))
    if not kept:
        return None
    meta = {"format": FORMAT, "planner": planner, "relabelled": len(kept),
            "num_agents": int(env_cfg.num_agents)}
    return demonstration_set(kept, meta)


def _split_by_length(batch: TensorDictBase, size: int) -> list[TensorDictBase]:
    """``[E, T]`` episodes regrouped by length into ``[size, T_i]`` batches, each cut after its
    longest episode's last labelled step (solved episodes are short, failed ones run to the
    cap: padding them all to the cap would multiply the update cost)."""
    valid = batch.get(STEP_VALID).squeeze(-1)  # [E, T]
    steps = torch.arange(valid.shape[1]).expand_as(valid)
    ends = torch.where(valid, steps + 1, torch.zeros_like(steps)).amax(dim=1)  # [E]
    order = torch.argsort(ends, stable=True)
    out = []
    for chunk in order.split(size):
        horizon = int(ends[chunk].max())
        if horizon > 0:
            out.append(batch[chunk, :horizon].clone())
    return out


def round_component(pre: Any, components: Sequence[PretrainComponent],
                     rounds: int) -> PretrainComponent:
    """The mixture component DAgger round ``rounds`` plays: ``(dagger_first_component +
    rounds) mod K``, so a warm-started run can begin where an earlier one stopped."""
    return components[(pre.dagger_first_component + rounds) % len(components)]


def play_round(cfg: Any, modules: Any, components: Sequence[PretrainComponent], run_dir: Path,
                seed: int, rounds: int, batches: list[TensorDictBase],
                deployed: Callable[[], contextlib.AbstractContextManager[None]],
                out_of_time: Callable[[], bool], should_stop: Callable[[], bool],
                label_counts: dict[str, int]) -> tuple[int, dict[str, Any]] | None:
    """Play, label and record DAgger round ``rounds``; append its batches to ``batches`` and
    return how many, with the round's trace. None when a stop request cut it: nothing is kept
    and a resumed phase plays the round again (same seed, same weights). A round cut by the
    budget keeps what it labelled."""
    pre = cfg.pretrain
    comp = round_component(cfg.pretrain, components, rounds)
    trace: dict[str, Any] = {}
    actor = dagger_actor(modules, pre, cfg.model, comp.env.fov,
                         derive_seed(seed, f"dagger-{rounds}"))
    counts: dict[str, int] = {}
    with deployed():
        corrections = collect_corrections(
            actor, comp.env, cfg.model, pre.dagger_episodes,
            seed + 1 + rounds, comp.planner, pre.dagger_time_limit, cfg.expert.inflation,
            should_stop=out_of_time, fallback=fallback_labeller(pre, comp.planner),
            counts=counts, trace=trace, shield=bool(pre.dagger_shield),
            swap=bool(pre.dagger_swap),
        )
    if should_stop():
        return None
    for k, v in counts.items():
        label_counts[k] = label_counts.get(k, 0) + v
    save_round(round_path(run_dir, rounds), trace["instances"], trace["actions"],
               corrections.get(EXPERT_ACTION).numpy(),
               corrections.get(STEP_VALID).squeeze(-1).numpy(), {"component": comp.name})
    new = _split_by_length(corrections, max(1, pre.batch_episodes // 2))
    batches.extend(new)
    return len(new), trace


def relabel_round(cfg: Any, run_dir: Path, rounds: int, comp: PretrainComponent,
                   batches: list[TensorDictBase], trace: dict[str, Any],
                   relabelled_batches: int, out_of_time: Callable[[], bool]) -> dict[str, int]:
    """Hard-state relabelling of round ``rounds`` (``pretrain.relabel_every``): the expert
    episodes from the worst windows of its ``trace``, within ``relabel_share`` of all batches
    (``relabelled_batches`` taken so far), appended to ``batches`` and recorded beside the
    round."""
    pre = cfg.pretrain
    if not pre.relabel_every or not trace or out_of_time():
        return {"batches": 0, "episodes": 0}
    hard = hard_state_demonstrations(
        trace, comp.env, pre.relabel_planner, pre.relabel_every,
        pre.relabel_threshold, pre.relabel_time_limit, cfg.expert.inflation,
    )
    # Capped share of the data: the relabelled states are the hardest ones, and a set made
    # mostly of them would forget the ordinary states the policy already solves.
    room = int(pre.relabel_share * len(batches)) - relabelled_batches
    if hard is None or room <= 0:
        return {"batches": 0, "episodes": 0}
    extra = replay_demonstrations(hard, comp.env, cfg.model, pre.batch_episodes,
                                  cfg.loss.gamma)[:room]
    hard.meta["taken_batches"] = len(extra)
    save_demonstrations(hard, round_path(run_dir, rounds, "relabelled"))
    batches.extend(extra)
    return {"batches": len(extra), "episodes": len(hard)}


def recorded_round(run_dir: Path, rounds: int, components: Sequence[PretrainComponent],
                    cfg: Any) -> list[TensorDictBase]:
    """The batches round ``rounds`` added, rebuilt from its records."""
    pre = cfg.pretrain
    comp = round_component(cfg.pretrain, components, rounds)
    record = load_round(round_path(run_dir, rounds))
    if record["meta"].get("component") != comp.name:
        raise ValueError(f"{round_path(run_dir, rounds)}: recorded on component "
                         f"{record['meta'].get('component')!r}, this mixture plays {comp.name!r}")
    corrections = replay_round(record, comp.env, cfg.model, STEP_KEYS)
    out = _split_by_length(corrections, max(1, pre.batch_episodes // 2))
    hard_path = round_path(run_dir, rounds, "relabelled")
    if hard_path.is_file():
        hard = load_demonstrations(hard_path)
        taken = int(hard.meta.get("taken_batches", 0))
        out.extend(replay_demonstrations(hard, comp.env, cfg.model, pre.batch_episodes,
                                         cfg.loss.gamma)[:taken])
    return out
