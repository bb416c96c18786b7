"""Time the CRAMP network on this machine: ``python -m cramp.bench model [PRESET ...]``.

Two figures per preset, on real env observations (``cramp.envs.make_env``, 20x20, density 0.1):
the collection forward pass (step mode, no grad) on ``envs x agents``, and one loss
forward + backward (recurrent mode) on a ``[loss_envs, steps]`` batch. The numbers in
docs/model.md come from this command (``python -m cramp.models.timing`` is the old name, kept).
It lives with the benchmarks because it needs the env and the loss, which sit above the models.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch
from torchrl.envs import TransformedEnv

from cramp.envs import make_env
from cramp.models.config import ModelConfig, model_preset
from cramp.models.policy import build_policy
from cramp.models.recurrent import policy_transforms
from cramp.objectives import CrampLoss, LossConfig, compute_advantage, make_value_estimator

__all__ = ["time_model"]


def _median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up (allocations, lazy kernels)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1e3)
    return sorted(samples)[len(samples) // 2]


def time_model(
    cfg: ModelConfig,
    envs: int = 64,
    agents: int = 8,
    loss_envs: int = 16,
    steps: int = 32,
    repeats: int = 5,
) -> dict[str, float]:
    """Median milliseconds of the collection forward and of a loss forward + backward."""
    modules = build_policy(cfg, agents)
    env = TransformedEnv(
        make_env(num_envs=envs, num_agents=agents, size=20, density=0.1, seed=0, max_steps=64),
        policy_transforms(cfg, agents),
    )
    with torch.no_grad():
        state = env.reset()
        forward_ms = _median_ms(lambda: modules.policy(state.clone()), repeats)
        rollout = env.rollout(steps, modules.policy, break_when_any_done=False)[:loss_envs]
    loss_cfg = LossConfig()
    batch = compute_advantage(make_value_estimator(loss_cfg, modules.critic), rollout)
    loss = CrampLoss(modules, loss_cfg)

    def update() -> None:
        modules.network.zero_grad(set_to_none=True)
        terms = loss(batch)
        sum(v for k, v in terms.items() if k.startswith("loss_")).backward()

    return {
        "parameters": float(sum(p.numel() for p in modules.network.parameters())),
        "forward_ms": forward_ms,
        "loss_backward_ms": _median_ms(update, repeats),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("presets", nargs="*", default=["default", "no_gnn", "cramp"])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--loss-envs", type=int, default=16)
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(
        f"| preset | parameters | forward {args.envs}x{args.agents} (ms) | "
        f"loss fwd+bwd [{args.loss_envs},{args.steps}]x{args.agents} (ms) |"
    )
    print("|---|---|---|---|")
    for name in args.presets:
        t = time_model(
            model_preset(name), args.envs, args.agents, args.loss_envs, args.steps, args.repeats
        )
        print(
            f"| {name} | {int(t['parameters']):,} | {t['forward_ms']:.1f} | "
            f"{t['loss_backward_ms']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
