"""Demonstration episodes for imitation learning (Paper III-C, as PRIMAL).

With probability ``p_demo`` an episode is a demonstration: at its reset
:func:`cramp.experts.demonstrations.demonstration` has the expert (``cramp.solve(instance,
planner=...)``) plan the whole episode and turns the plan into joint actions for the env's
collision system (`plan_to_actions`), and the env emits them step by step as
``("agents","expert_action")`` with a root ``demonstration`` flag. The collection policy
replays them (:func:`with_expert_override`), so the batch holds the actions that were executed,
and the loss trains those rows with the imitation term instead of the RL terms.

An expert failure or time-out (``time_limit``) just makes the episode an RL one; it is counted
in ``expert_failures``, never retried, so a hard instance cannot stall a collector worker
longer than one ``time_limit``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from cramp.contracts import ACTION, DEMONSTRATION, EXPERT_ACTION, GROUP, NUM_ACTIONS
from cramp.experts.demonstrations import demonstration
from cramp.experts.registry import planner_spec

EXPERT_FAILURES = "expert_failures"

class DemonstrationTransform(Transform):
    """Env transform that turns episodes into expert demonstrations (Paper III-C).

    Reads the instance env b just reset to from the base env (``base_env.world.instances[b]``),
    decides with probability ``p_demo`` whether it is a demonstration, plans it and emits the
    plan's next joint action as ``("agents","expert_action")`` (stay outside demonstrations),
    the root flag ``demonstration`` and the running count ``expert_failures``.

    The draw for env b's k-th episode comes from ``SeedSequence((env seed, b, k))``, so it is a
    function of the env's seed and history only (reseeding the env restarts it).
    """

    def __init__(
        self,
        num_envs: int,
        num_agents: int,
        p_demo: float,
        planner: str,
        time_limit: float,
        inflation: float = 2.0,
        collision_system: str = "priority",
    ) -> None:
        super().__init__(in_keys=[], out_keys=[EXPERT_ACTION, DEMONSTRATION, EXPERT_FAILURES])
        self.num_envs = int(num_envs)
        self.num_agents = int(num_agents)
        self.p_demo = float(p_demo)
        self.planner = planner
        self.time_limit = float(time_limit)
        self.inflation = float(inflation)
        self.collision_system = collision_system
        self._plans: list[np.ndarray | None] = [None] * self.num_envs
        self._cursor = np.zeros(self.num_envs, dtype=np.int64)
        self._episode = np.zeros(self.num_envs, dtype=np.int64)
        self._failures = np.zeros(self.num_envs, dtype=np.int64)
        self._seen_seed: int | None = None

    # -- specs ------------------------------------------------------------------------------------
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        b, a = self.num_envs, self.num_agents
        observation_spec[GROUP][EXPERT_ACTION[1]] = Categorical(
            NUM_ACTIONS, shape=(b, a), dtype=torch.int64, device=observation_spec.device
        )
        observation_spec[DEMONSTRATION] = Categorical(
            2, shape=(b, 1), dtype=torch.bool, device=observation_spec.device
        )
        observation_spec[EXPERT_FAILURES] = Unbounded(
            shape=(b, 1), dtype=torch.int64, device=observation_spec.device
        )
        return observation_spec

    # -- planning ---------------------------------------------------------------------------------
    def _world(self) -> Any:
        return self.parent.base_env.world

    def _plan(self, instance: Any) -> np.ndarray | None:
        # The expert's options come from its registration: ``inflation`` goes to the planners
        # that accept it (ODrM*), no other.
        options = {"inflation": self.inflation} if "inflation" in planner_spec(
            self.planner).options else {}
        demo = demonstration(instance, self.planner, self.collision_system,
                             time_limit=self.time_limit, **options)
        return demo.actions if demo.ok else None

    def _start_episodes(self, envs: np.ndarray) -> None:
        world = self._world()
        seed = int(getattr(world, "_seed", 0))
        if seed != self._seen_seed:
            # The env was reseeded: restart the per-env episode numbering with it.
            self._seen_seed = seed
            self._episode[:] = 0
        for b in envs:
            draw = np.random.default_rng(
                np.random.SeedSequence((seed, int(b), int(self._episode[b])))
            ).random()
            self._episode[b] += 1
            self._plans[b] = None
            self._cursor[b] = 0
            if draw < self.p_demo:
                plan = self._plan(world.instances[b])
                if plan is None:
                    self._failures[b] += 1
                else:
                    self._plans[b] = plan

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        actions = np.zeros((self.num_envs, self.num_agents), dtype=np.int64)
        flags = np.zeros((self.num_envs, 1), dtype=np.bool_)
        for b, plan in enumerate(self._plans):
            if plan is None:
                continue
            flags[b] = True
            if self._cursor[b] < len(plan):
                actions[b] = plan[self._cursor[b]]
        device = td.device
        td.set(EXPERT_ACTION, torch.as_tensor(actions, device=device))
        td.set(DEMONSTRATION, torch.as_tensor(flags, device=device))
        td.set(EXPERT_FAILURES, torch.as_tensor(self._failures[:, None].copy(), device=device))
        return td

    # -- TorchRL hooks ----------------------------------------------------------------------------
    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if reset is None:
            envs = np.arange(self.num_envs)
        else:
            envs = np.flatnonzero(reset.reshape(self.num_envs).cpu().numpy())
        self._start_episodes(envs)
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        demo = tensordict.get(DEMONSTRATION, None)
        executed = tensordict.get(ACTION).cpu().numpy()
        for b, plan in enumerate(self._plans):
            if plan is None:
                continue
            expected = plan[self._cursor[b]] if self._cursor[b] < len(plan) else None
            replayed = demo is not None and bool(demo[b].item())
            if expected is None or not replayed or not np.array_equal(executed[b], expected):
                # The policy did not replay the plan (or it ran out): the rest is RL.
                self._plans[b] = None
                continue
            self._cursor[b] += 1
        return self._write(next_tensordict)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict


class _Override(nn.Module):
    """``action <- expert_action`` in demonstration envs (broadcast over agents)."""

    def forward(
        self, action: torch.Tensor, expert_action: torch.Tensor, demonstration: torch.Tensor
    ) -> torch.Tensor:
        flag = demonstration.reshape(*demonstration.shape[:-1], 1).expand_as(action)
        return torch.where(flag, expert_action, action)


def with_expert_override(policy: TensorDictModule | TensorDictSequential) -> TensorDictSequential:
    """The collection ``policy`` followed by the replay of the expert's action where the env is
    in a demonstration episode; the stored ``("agents","action")`` is the executed action."""
    override = TensorDictModule(
        _Override(), in_keys=[ACTION, EXPERT_ACTION, DEMONSTRATION],
        out_keys=[ACTION],
    )
    return TensorDictSequential(policy, override)
