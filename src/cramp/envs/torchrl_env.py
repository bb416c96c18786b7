"""TorchRL face of the grid world: `CrampEnv` (an `EnvBase`) and the `make_env` factory.

`CrampEnv` wraps a `GridWorld` and converts its numpy outputs to tensors under the keys of
docs/architecture.md: per-agent data under the group ``"agents"`` (batch ``[B, A]``), episode
flags and counters at the root (batch ``[B]``). Resets are per env (root ``_reset``); an agent on
its goal is an observation, never a done that resets anything.

`make_env` is a module-level function, so ``functools.partial(make_env, ...)`` is a picklable
factory for collector worker processes (spawn).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from cramp.contracts import GROUP
from cramp.envs.config import REWARD_TERMS, EnvConfig
from cramp.envs.samplers import FixedInstances, InstanceSampler, RandomInstances
from cramp.envs.simulator import GridWorld

__all__ = ["CrampEnv", "make_env"]


# Simulator outputs shaped [B, A] that TorchRL wants as [B, A, 1].
_PER_AGENT_SCALARS = ("on_goal", "crowd_density", "blocking", "moved")
# Simulator outputs copied under the group unchanged.
_PER_AGENT_ARRAYS = (
    "observation", "goal_vector", "action_mask", "position", "goal", "collisions",
    "neighbor_index", "neighbor_offset", "neighbor_weight", "neighbor_mask",
)


class CrampEnv(EnvBase):
    """Batched multi-agent MAPF env (Paper III-A, III-E, III-F); build it with `make_env`."""

    _allow_done_after_reset = False

    def __init__(self, world: GridWorld, device: str | torch.device = "cpu") -> None:
        super().__init__(device=device, batch_size=torch.Size([world.num_envs]))
        self.world = world
        self.num_agents = world.num_agents
        self._make_specs()

    # -- specs -----------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        a = self.num_agents
        config = self.world.config
        fov, n = config.fov, config.max_neighbors
        channels = config.observation_channels  # 4, or 8 with the cost-to-go channels

        def flag(*shape: int) -> Categorical:
            return Categorical(2, shape=shape, dtype=torch.bool)

        def real(*shape: int) -> Unbounded:
            return Unbounded(shape=shape, dtype=torch.float32)

        def integer(*shape: int) -> Unbounded:
            return Unbounded(shape=shape, dtype=torch.int64)

        agents = Composite(
            observation=Bounded(0, 1, shape=(a, channels, fov, fov), dtype=torch.uint8),
            goal_vector=real(a, 3),
            action_mask=Binary(n=5, shape=(a, 5), dtype=torch.bool),
            position=integer(a, 2),
            goal=integer(a, 2),
            reward_terms=Composite(
                {name: real(a, 1) for name in REWARD_TERMS}, shape=(a,)
            ),
            collisions=integer(a, 3),
            moved=flag(a, 1),
            on_goal=flag(a, 1),
            crowd_density=real(a, 1),
            blocking=real(a, 1),
            neighbor_index=integer(a, n),
            neighbor_offset=integer(a, n, 2),
            neighbor_weight=real(a, n),
            neighbor_mask=flag(a, n),
            shape=(a,),
        )
        self.full_observation_spec_unbatched = Composite(
            agents=agents,
            step_count=integer(1),
            episode_collisions=integer(3),
            episode_moves=integer(1),
        )
        self.full_action_spec_unbatched = Composite(
            agents=Composite(action=Categorical(5, shape=(a,), dtype=torch.int64), shape=(a,))
        )
        self.full_reward_spec_unbatched = Composite(
            agents=Composite(reward=real(a, 1), shape=(a,))
        )
        self.full_done_spec_unbatched = Composite(
            done=flag(1),
            terminated=flag(1),
            truncated=flag(1),
            agents=Composite(done=flag(a, 1), terminated=flag(a, 1), shape=(a,)),
        )

    # -- conversion ------------------------------------------------------------------------------
    def _to_tensordict(self, out: dict[str, Any], with_reward: bool) -> TensorDict:
        """Wrap the simulator's arrays as the output TensorDict with as little work as possible.

        Every array of ``out`` is freshly allocated by the simulator, so the tensors share its
        memory (no copy); shapes are exactly the specs', so the TensorDicts are built with
        ``TensorDict._new_unsafe`` (no per-key validation: that was a third of the wrapper's
        time). The tests compare every key's shape and dtype with the specs (check_env_specs).
        """
        b, a = self.world.num_envs, self.num_agents
        device = self.device
        from_numpy = torch.from_numpy
        agents_batch = torch.Size([b, a])
        # The simulator hands out fresh arrays, so the tensors share their memory safely.
        group: dict[str, Any] = {name: from_numpy(out[name]) for name in _PER_AGENT_ARRAYS}
        for name in _PER_AGENT_SCALARS:
            group[name] = from_numpy(out[name].reshape(b, a, 1))
        terms = out["reward_terms"]
        terms_td = {name: from_numpy(terms[name].reshape(b, a, 1)) for name in REWARD_TERMS}
        done_array = out["done"]
        terminated_array = out["terminated"]
        # The per-agent copies of the root flags, as fresh arrays (never views of the root's).
        group_done = from_numpy(np.repeat(done_array, a).reshape(b, a, 1))
        group_terminated = from_numpy(np.repeat(terminated_array, a).reshape(b, a, 1))
        root = {
            "done": from_numpy(done_array.reshape(b, 1)),
            "terminated": from_numpy(terminated_array.reshape(b, 1)),
            "truncated": from_numpy(out["truncated"].reshape(b, 1)),
            "step_count": from_numpy(out["step_count"].reshape(b, 1)),
            "episode_collisions": from_numpy(out["episode_collisions"]),
            "episode_moves": from_numpy(out["episode_moves"].reshape(b, 1)),
        }
        reward = from_numpy(out["reward"].reshape(b, a, 1)) if with_reward else None
        if device is not None and device.type != "cpu":
            group = {name: value.to(device) for name, value in group.items()}
            terms_td = {name: value.to(device) for name, value in terms_td.items()}
            group_done, group_terminated = group_done.to(device), group_terminated.to(device)
            root = {name: value.to(device) for name, value in root.items()}
            reward = None if reward is None else reward.to(device)
        group["reward_terms"] = TensorDict._new_unsafe(terms_td, batch_size=agents_batch,
                                                       device=device)
        group["done"] = group_done
        group["terminated"] = group_terminated
        if reward is not None:
            group["reward"] = reward
        root = {GROUP: TensorDict._new_unsafe(group, batch_size=agents_batch, device=device),
                **root}
        return TensorDict._new_unsafe(root, batch_size=self.batch_size, device=device)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        """`EnvBase`'s post-step pass only reshapes rewards and fills in missing done keys;
        `_to_tensordict` already emits every reward and done key in its spec shape, so that
        pass is skipped unless TorchRL's optional type checks are on."""
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    # -- EnvBase hooks ---------------------------------------------------------------------------
    def step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """`EnvBase.step` without its generic work for the plain call: a `TensorDict` of the
        env's batch and device with no ``"_step"`` (partial steps) and no preset ``"next"``.
        It then only runs `_step` (whose output already has every key in its spec shape, see
        `_step_proc_data`) and stores the result under ``"next"`` exactly as `EnvBase.step`
        does; any other call, and any call with ``run_type_checks``, goes to `EnvBase.step`."""
        if (
            type(tensordict) is not TensorDict
            or self.run_type_checks
            or tensordict.batch_size != self.batch_size
            or tensordict.device != self.device
        ):
            return super().step(tensordict)
        keys = tensordict.keys()
        if "_step" in keys or "next" in keys:
            return super().step(tensordict)
        tensordict._set_str(
            "next", self._step(tensordict), inplace=False, validated=True, non_blocking=False
        )
        return tensordict

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDict:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.batch_size).cpu().numpy()
        return self._to_tensordict(self.world.reset(mask), with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        actions = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        return self._to_tensordict(self.world.step(actions), with_reward=True)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.world.seed(seed)


def make_env(
    num_envs: int | None = None,
    num_agents: int | None = None,
    size: int | None = None,
    density: float | None = None,
    seed: int = 0,
    *,
    instances: Sequence[Any] | None = None,
    sampler: InstanceSampler | None = None,
    config: EnvConfig | None = None,
    device: str | torch.device = "cpu",
    **overrides: Any,
) -> CrampEnv:
    """Build the batched TorchRL env (batch ``[num_envs]``, agents under ``"agents"``).

    Episodes come from exactly one of: ``instances`` (env b always resets to ``instances[b]``;
    ``num_envs`` defaults to their count), ``sampler`` (an `InstanceSampler`, e.g. the
    curriculum), or random instances of ``size`` x ``size`` at obstacle ``density`` with
    ``num_agents`` agents (defaults 20, 0.3, 8; ``num_envs`` defaults to 1). ``config`` sets the
    rules (`EnvConfig`); keyword ``overrides`` replace any of its fields (``max_steps=``,
    ``collision_system=``, ``blocking=``, ``reward=RewardConfig(...)`` or a mapping of reward
    fields such as ``reward={"blocking_enabled": True}`` for the blocking penalty, ...).
    ``seed`` seeds the per-env instance streams.
    """
    base = config if config is not None else EnvConfig()
    if not isinstance(base, EnvConfig):
        raise ValueError(f"config must be an EnvConfig, got {type(base).__name__}")
    config = base.replace(**overrides) if overrides else dataclasses.replace(base)
    config.validate()
    if instances is not None and sampler is not None:
        raise ValueError("pass either instances= or sampler=, not both")
    if instances is not None:
        random_args = {"size": size, "density": density}
        given = sorted(k for k, v in random_args.items() if v is not None)
        if given:
            raise ValueError(f"{given} only apply to random instances, not with instances=")
        sampler = FixedInstances(instances)
        if num_envs is None:
            num_envs = len(sampler)
        elif num_envs != len(sampler):
            raise ValueError(
                f"num_envs={num_envs} but {len(sampler)} instances were given (env b plays "
                "instance b)"
            )
    elif sampler is None:
        sampler = RandomInstances(
            size=20 if size is None else size,
            density=0.3 if density is None else density,
            num_agents=8 if num_agents is None else num_agents,
        )
    if num_agents is not None and num_agents != sampler.num_agents:
        raise ValueError(
            f"num_agents={num_agents} does not match the {sampler.num_agents} agents of the "
            "instances"
        )
    world = GridWorld(
        num_envs=1 if num_envs is None else num_envs,
        num_agents=sampler.num_agents,
        config=config,
        sampler=sampler,
        seed=seed,
    )
    return CrampEnv(world, device=device)
