"""Inference: loading a trained policy and executing it (decoding, masks, the PIBT shield).

The layer between the models and everything that runs a policy (training's held-out
evaluation, ``cramp.solve(planner="policy")``, ``python -m cramp.evaluate`` and
``python -m cramp.render``). It imports the env, the experts (the shield) and the models,
never ``cramp.training``::

    from cramp.policy import Execution, load_policy, acting_policy, episode_env, run_episodes

    stored, modules = load_policy("runs/a", num_agents=8)     # or None: the shipped policy
    execution = Execution(decode="sample", temperature=0.5, mask="walls", shield="pibt")
    env = episode_env(instances, stored.env, "priority", 256,
                      transform=policy_transforms(stored.model, 8))
    results = run_episodes(env, acting_policy(modules, execution, stored.env.fov), 256,
                           shield=execution.shielded, swap=execution.swap)

Modules: `checkpoint` (the file format's read side), `stored` (the env rules and model sizes a
file stores), `loading` (resolving and loading files), `pretrained` (the shipped default),
`decoding` (`Execution`, `ActionDecoder`), `fast` (the acting policy as one plain-tensor module
with identical outputs, which episodes use), `threads` (the torch thread count of inference: one
unless ``CRAMP_TORCH_THREADS`` says otherwise), `rollout` (episodes, the shield hook) and
`planner` (``planner="policy"``).
"""

from cramp.policy.checkpoint import CheckpointError
from cramp.policy.decoding import (
    ACTION_ORDER,
    DECODES,
    MASKS,
    SHIELDS,
    ActionDecoder,
    Execution,
    acting_policy,
    check_guidance,
)
from cramp.policy.fast import FastActingPolicy, fast_policy
from cramp.policy.loading import load_policy, resolve_checkpoint
from cramp.policy.planner import EXECUTION_OPTIONS, check_options, solve_with_policy
from cramp.policy.pretrained import default_policy_path, describe_default_policy
from cramp.policy.rollout import (
    EpisodeResults,
    Policy,
    act,
    act_on_live,
    episode_env,
    greedy_episodes,
    run_episodes,
    shield_for,
)
from cramp.policy.stored import StoredPolicyConfig, stored_policy_config
from cramp.policy.threads import inference_threads, torch_threads

__all__ = [
    "ACTION_ORDER",
    "DECODES",
    "EXECUTION_OPTIONS",
    "MASKS",
    "SHIELDS",
    "ActionDecoder",
    "CheckpointError",
    "EpisodeResults",
    "Execution",
    "FastActingPolicy",
    "Policy",
    "StoredPolicyConfig",
    "act",
    "act_on_live",
    "acting_policy",
    "check_guidance",
    "check_options",
    "default_policy_path",
    "describe_default_policy",
    "episode_env",
    "fast_policy",
    "greedy_episodes",
    "inference_threads",
    "load_policy",
    "resolve_checkpoint",
    "run_episodes",
    "shield_for",
    "solve_with_policy",
    "stored_policy_config",
    "torch_threads",
]
