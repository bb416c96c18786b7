"""How a learned policy's logits become actions: decoding, action masks and the shield choice.

The network (paper III-B, Fig. 3) outputs five logits per agent. Turning them into moves is a
choice of the user, not of the weights (CS-PIBT, Veerapaneni et al., ICAPS 2024):

- ``decode``: ``"greedy"`` takes the best-scored action (the paper's evaluation, PRIMAL's
  tester); ``"sample"`` draws from ``softmax(logits / temperature)`` (SCRIMP, MAPF-GPT and
  Follower sample at test time), seeded so the same seed gives the same paths.
- ``mask``: ``"valid"`` scores only PRIMAL's valid actions (no stepping back, no stepping into
  a cell held *now*: the env's ``("agents", "action_mask")``); ``"walls"`` removes only moves
  into obstacles or off the map, read from the agent's own observation (channel 3 at the four
  cells next to it); ``"none"`` scores all five.
- ``shield``: ``"none"`` executes the decoded action as is; ``"pibt"`` hands the whole ranking
  to the CS-PIBT shield (:mod:`cramp.experts.shield`), which returns collision-free moves;
  ``"pibt_swap"`` is the same shield with PIBT's swap technique (Okumura, IJCAI 2023): two
  agents meeting head-on in a corridor back out together instead of pushing each other.
- ``guidance``: 0 ranks by the policy alone. ``g > 0`` adds ``g`` to the score of each move
  that shortens the agent's BFS distance to its goal, ``-g`` to each other move and 0 to
  staying, read from the agent's own cost-to-go channels (``env.heuristic_channels``, at the
  agent's cell), so it stays decentralised. As ``g`` grows the ranking becomes PIBT's
  candidate order (closer, then stay, then farther) with the policy breaking the ties within
  each group: learned tie-breaking of PIBT (Okumura and Nagai 2025 measure how much PIBT's
  ties matter), a different thing from the policy's own choice; tables label it ``+g<g>``.

Every decoding writes ``("agents", "action_order")``: the five actions of each agent, best
first (sampling draws the order without replacement by the Gumbel-top-k trick), allowed actions
before masked ones. ``("agents", "action")`` is its first entry, so ``greedy`` with ``valid`` is
exactly the argmax of the masked logits that the policy was always evaluated with.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from cramp.contracts import MOVE_DELTA_TUPLES
from cramp.envs.observe import CHANNEL_HEURISTIC, CHANNEL_OBSTACLES
from cramp.models import CrampModules, keys

__all__ = [
    "ACTION_ORDER",
    "DECODES",
    "MASKS",
    "SHIELDS",
    "ActionDecoder",
    "Execution",
    "acting_policy",
    "check_guidance",
]

DECODES = ("greedy", "sample")
MASKS = ("valid", "walls", "none")
SHIELDS = ("none", "pibt", "pibt_swap")

ACTION_ORDER = keys.agent_key("action_order")
"""int64 ``[*B, A, 5]``: each agent's actions, most preferred first."""

# The cell each move leads to, as (row, col) offsets from the agent's window cell.
_MOVE_OFFSETS = MOVE_DELTA_TUPLES


def _finite(value: Any) -> bool:
    """A finite real number (not a bool, which Python counts as an integer)."""
    return (not isinstance(value, bool) and isinstance(value, numbers.Real)
            and math.isfinite(value))


@dataclass(frozen=True)
class Execution:
    """How a policy acts: ``decode``, ``temperature`` (sample only), ``mask``, ``shield`` and the
    ``seed`` of the sampling. The defaults are the pure policy (no shield, PRIMAL's mask) with
    sampled decoding, the best unshielded execution measured on held-out random instances
    (docs/results.md, "Choosing the defaults"); ``decode="greedy"`` is the paper's own
    evaluation."""

    decode: str = "sample"
    temperature: float = 1.0
    mask: str = "valid"
    shield: str = "none"
    seed: int = 0
    guidance: float = 0.0

    def problems(self) -> list[str]:
        """Every invalid argument, one message each, naming it and the allowed values."""
        out = []
        for name, allowed in (("decode", DECODES), ("mask", MASKS), ("shield", SHIELDS)):
            value = getattr(self, name)
            if value not in allowed:
                out.append(
                    f"argument '{name}': unknown value {value!r}; allowed: {', '.join(allowed)}"
                )
        t = self.temperature
        if not _finite(t) or t <= 0:
            out.append(f"argument 'temperature' must be a finite number > 0, got {t!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral):
            out.append(f"argument 'seed' must be an integer, got {self.seed!r}")
        g = self.guidance
        if not _finite(g) or g < 0:
            out.append(f"argument 'guidance' must be a finite number >= 0, got {g!r}")
        return out

    def validate(self) -> Execution:
        """Raise one ``ValueError`` listing every invalid argument; return ``self`` if valid."""
        problems = self.problems()
        if problems:
            raise ValueError("; ".join(problems))
        return self

    @property
    def shielded(self) -> bool:
        """True when a collision shield changes the decoded actions (not the pure policy)."""
        return self.shield != "none"

    @property
    def swap(self) -> bool:
        """True when the shield uses PIBT's swap technique (``shield="pibt_swap"``)."""
        return self.shield == "pibt_swap"

    def label(self) -> str:
        """A short name such as ``greedy/valid`` or ``sample(T=0.5)/walls+pibt``."""
        decode = self.decode if self.decode == "greedy" else f"sample(T={self.temperature:g})"
        shield = "" if self.shield == "none" else f"+{self.shield}"
        guided = f"+g{self.guidance:g}" if self.guidance else ""
        return f"{decode}/{self.mask}{shield}{guided}"

    def as_dict(self) -> dict[str, Any]:
        return {
            "decode": self.decode,
            "temperature": float(self.temperature),
            "mask": self.mask,
            "shield": self.shield,
            "seed": int(self.seed),
            "guidance": float(self.guidance),
        }


class ActionDecoder(nn.Module):
    """``(logits, action_mask, observation) -> (action, action_order)`` under an `Execution`.

    Deterministic in any TorchRL exploration mode (a collector's ``RANDOM`` context cannot turn
    greedy decoding into sampling); sampling uses its own seeded generator.
    """

    def __init__(self, execution: Execution, fov: int) -> None:
        super().__init__()
        self.execution = execution.validate()
        self.center = int(fov) // 2
        self.generator = torch.Generator().manual_seed(int(execution.seed))

    def allowed(self, action_mask: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        """bool ``[*B, A, 5]``: the actions the mask leaves to the ranking (stay always)."""
        kind = self.execution.mask
        if kind == "valid":
            return action_mask.to(torch.bool)
        if kind == "none":
            return torch.ones_like(action_mask, dtype=torch.bool)
        walls = observation[..., CHANNEL_OBSTACLES, :, :]
        c = self.center
        blocked = [walls[..., c + dr, c + dc] != 0 for dr, dc in _MOVE_OFFSETS]
        free = ~torch.stack(blocked, dim=-1)
        return torch.cat([torch.ones_like(free[..., :1]), free], dim=-1)

    def score(self, logits: torch.Tensor, observation: torch.Tensor | None = None) -> torch.Tensor:
        """float32 ``[*B, A, 5]``: what the ranking sorts, best first: the logits (greedy), or
        ``logits / temperature`` plus Gumbel noise from the decoder's generator (sample; one
        draw per call, so the same seed and calls give the same scores); plus the cost-to-go
        term of ``guidance`` (read from ``observation``, which it then needs)."""
        score = self._policy_score(logits)
        if self.execution.guidance:
            if observation is None:
                raise ValueError("guidance needs the observation (its cost-to-go channels)")
            score = score + float(self.execution.guidance) * self.progress(observation)
        return score

    def progress(self, observation: torch.Tensor) -> torch.Tensor:
        """float32 ``[*B, A, 5]``: 0 for staying, +1 for a move that shortens the agent's BFS
        distance to its goal, -1 for any other move, from channel ``4 + k`` (move ``k + 1``) at
        the agent's own cell. Raises ``ValueError`` without the cost-to-go channels."""
        channels = observation.shape[-3]
        if channels < CHANNEL_HEURISTIC + 4:
            raise ValueError(
                f"guidance needs the cost-to-go channels (env.heuristic_channels=true, "
                f"{CHANNEL_HEURISTIC + 4} observation channels); this observation has {channels}"
            )
        c = self.center
        # Out of place: .to() returns the caller's tensor itself when it is float32 already.
        closer = observation[..., CHANNEL_HEURISTIC:CHANNEL_HEURISTIC + 4, c, c]
        moves = closer.to(torch.float32) * 2.0 - 1.0
        return torch.cat([torch.zeros_like(moves[..., :1]), moves], dim=-1)

    def _policy_score(self, logits: torch.Tensor) -> torch.Tensor:
        score = logits.to(torch.float32)
        if self.execution.decode == "sample":
            uniform = torch.rand(score.shape, generator=self.generator).to(score.device)
            tiny = torch.finfo(torch.float32).tiny
            # -log(-log(u)) in place on the fresh draw (a policy step is a few small tensors,
            # so temporaries cost as much as the arithmetic); adding it to logits / T is the
            # same single rounding as logits / T + gumbel.
            gumbel = uniform.clamp_(tiny, 1.0 - 1e-7).log_().neg_().log_().neg_()
            score = gumbel.add_(score / float(self.execution.temperature))
        return score

    def forward(
        self, logits: torch.Tensor, action_mask: torch.Tensor, observation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        allowed = self.allowed(action_mask, observation)
        score = self.score(logits, observation)
        # Best score first (stable: ties keep the lower action index, as argmax does), then
        # allowed actions before masked ones, each group still in score order.
        order = torch.sort(score, dim=-1, descending=True, stable=True).indices
        masked_last = (~allowed).gather(-1, order).to(torch.int8)
        order = order.gather(-1, torch.sort(masked_last, dim=-1, stable=True).indices)
        return order[..., 0], order


def check_guidance(execution: Execution, heuristic_channels: bool, where: str) -> None:
    """``ValueError`` naming ``where`` (the checkpoint) when ``execution.guidance`` is set for a
    policy whose stored env has no cost-to-go channels to read it from."""
    if execution.guidance and not heuristic_channels:
        raise ValueError(
            f"{where}: guidance={execution.guidance:g} needs the cost-to-go channels, and this "
            "policy was trained without them (env.heuristic_channels=false); use guidance=0"
        )


def acting_policy(modules: CrampModules, execution: Execution, fov: int) -> TensorDictSequential:
    """The network's trunk and logits head followed by an `ActionDecoder`: a TensorDict module
    writing ``("agents", "action")``, ``("agents", "action_order")`` and the next recurrent
    state (nothing else is kept). The episodes of the inference entry points run it as one
    plain-tensor module with identical outputs (:func:`cramp.policy.fast.fast_policy`, which
    `cramp.policy.rollout.run_episodes` applies)."""
    decoder = TensorDictModule(
        ActionDecoder(execution, fov),
        in_keys=[keys.LOGITS, keys.ACTION_MASK, keys.OBSERVATION],
        out_keys=[keys.ACTION, ACTION_ORDER],
    )
    next_state = [("next", *keys.STATE_H), ("next", *keys.STATE_C)]
    policy = TensorDictSequential(
        modules.trunk,
        modules.logits_head,
        decoder,
        selected_out_keys=[keys.ACTION, ACTION_ORDER, *next_state],
    )
    # What `cramp.policy.fast.fast_policy` needs to run the same policy as one module.
    policy.cramp_acting = (modules, decoder.module)
    return policy
