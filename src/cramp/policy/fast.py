"""The fast acting policy: the network on plain tensors, then decoding, as one module.

`acting_policy` (:mod:`cramp.policy.decoding`) builds the acting policy from TensorDict
modules: trunk, logits head and `ActionDecoder`, about 20 module calls and as many TensorDict
reads and writes per step, which cost several times the network's arithmetic at the sizes this
package runs (docs/performance.md, "Policy inference"). `FastActingPolicy` reads the inputs
from the tensordict once, runs :class:`cramp.models.fast.InferenceNetwork` and ranks the
actions in one numba pass, and writes the same four keys: ``("agents", "action")``,
``("agents", "action_order")`` and the next recurrent state under ``"next"``. Its outputs are
identical to the TensorDict modules' (the logits bit for bit, hence the same greedy actions and,
from the same seed, the same sampled ones; tests/test_policy_fast.py plays whole episodes both
ways).

`fast_policy(policy)` swaps the fast module in for a policy made by `acting_policy` when it can
run it (float32 CPU parameters; no autograd is needed in an episode). The inference entry
points (``cramp.solve(planner="policy")``, the evaluation runner, ``python -m cramp.bench``)
go through it; ``CRAMP_FAST_POLICY=0`` turns it off, to compare or to rule it out.
"""

from __future__ import annotations

import os
from typing import Any

import numba
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from cramp.models import CrampModules, keys
from cramp.models.fast import InferenceNetwork

__all__ = ["FAST_ENV", "FastActingPolicy", "fast_approximate", "fast_enabled", "fast_policy",
           "rank_actions"]

FAST_ENV = "CRAMP_FAST_POLICY"
"""Environment variable: ``0`` (or ``false``/``off``/``no``) keeps the TensorDict modules;
``approx`` opts in to the approximate network (`fast_approximate`)."""

ACTION_ORDER = keys.agent_key("action_order")
_IN_KEYS = [
    keys.OBSERVATION, keys.GOAL_VECTOR, keys.IS_INIT, keys.STATE_H, keys.STATE_C,
    keys.NEIGHBOR_INDEX, keys.NEIGHBOR_OFFSET, keys.NEIGHBOR_MASK, keys.ACTION_MASK,
]
_NEXT_H = ("next", *keys.STATE_H)
_NEXT_C = ("next", *keys.STATE_C)


def fast_enabled() -> bool:
    """False when ``CRAMP_FAST_POLICY`` is set to 0 / false / off / no."""
    return os.environ.get(FAST_ENV, "1").strip().lower() not in {"0", "false", "off", "no"}


def fast_approximate() -> bool:
    """True when ``CRAMP_FAST_POLICY`` is ``approx`` (or ``approximate``): the fast module then
    runs the network's approximate mode (`InferenceNetwork`'s ``approximate``: logits close to
    the modules', not bit-identical). Off by default."""
    return os.environ.get(FAST_ENV, "1").strip().lower() in {"approx", "approximate"}


@numba.njit(cache=True)
def _rank(score: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Each row's actions best first: allowed before masked, then by descending score (NaN
    first, as ``torch.sort`` puts it), ties by action index. A stable insertion sort, so the
    result is that of `ActionDecoder`'s two stable sorts."""
    rows, width = score.shape
    order = np.empty((rows, width), dtype=np.int64)
    for r in range(rows):
        for i in range(width):
            j = i
            while j > 0:
                k = order[r, j - 1]
                if allowed[r, i] != allowed[r, k]:
                    before = allowed[r, i]
                else:
                    a, b = score[r, i], score[r, k]
                    if np.isnan(a):
                        before = not np.isnan(b)
                    elif np.isnan(b):
                        before = False
                    else:
                        before = a > b
                if not before:
                    break
                order[r, j] = k
                j -= 1
            order[r, j] = i
    return order


def rank_actions(score: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """int64 ``[*B, A, 5]``: the ranking `ActionDecoder` returns for these scores and mask."""
    shape = score.shape
    flat_score = np.ascontiguousarray(score.detach().reshape(-1, shape[-1]).numpy())
    flat_allowed = np.ascontiguousarray(allowed.reshape(-1, shape[-1]).numpy())
    return torch.from_numpy(_rank(flat_score, flat_allowed)).view(shape)


class FastActingPolicy(TensorDictModuleBase):
    """`acting_policy`'s module run as one call: network, then decoding (see the module
    docstring). ``decoder`` is an `ActionDecoder`; its scores (and so its seeded sampling) are
    used as they are, only the ranking runs in numba. ``approximate=True`` runs the network's
    approximate mode (opt-in; not bit-identical, see `InferenceNetwork`)."""

    def __init__(self, modules: CrampModules, decoder: Any, approximate: bool = False) -> None:
        super().__init__()
        self.in_keys = list(_IN_KEYS)
        self.out_keys = [keys.ACTION, ACTION_ORDER, _NEXT_H, _NEXT_C]
        self.network = InferenceNetwork(modules, approximate=approximate)
        self.decoder = decoder
        # Not `self.modules`: that would hide nn.Module.modules().
        self.cramp_modules = modules

    def _outputs(self, inputs: list[torch.Tensor]) -> list[torch.Tensor]:
        obs, goal, is_init, h, c, index, offset, mask, action_mask = inputs
        with torch.no_grad():
            logits, next_h, next_c = self.network(obs, goal, is_init, h, c, index, offset, mask)
            allowed = self.decoder.allowed(action_mask, obs)
            order = rank_actions(self.decoder.score(logits, obs), allowed)
        return [order[..., 0], order, next_h, next_c]

    def _write(self, td: TensorDictBase, outputs: list[torch.Tensor]) -> TensorDictBase:
        action, order, next_h, next_c = outputs
        td.set(keys.ACTION, action)
        td.set(ACTION_ORDER, order)
        td.set(_NEXT_H, next_h)
        td.set(_NEXT_C, next_c)
        return td

    def _inputs(self, tensordict: TensorDictBase) -> list[torch.Tensor]:
        if keys.IS_INIT not in tensordict.keys():
            raise KeyError(
                "FastActingPolicy: the tensordict has no root 'is_init'; the env needs the "
                "InitTracker transform (use cramp.models.policy_transforms)"
            )
        inputs = [tensordict.get(key, None) for key in _IN_KEYS]
        if inputs[3] is None or inputs[4] is None:
            # No primer: the LSTM starts from zeros, as LSTMModule does without a state.
            shape = (*inputs[0].shape[:2], *self.network.state_shape)
            inputs[3] = torch.zeros(shape)
            inputs[4] = torch.zeros(shape)
        return inputs

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict, self._outputs(self._inputs(tensordict)))

    def act_on_live(self, tensordict: TensorDictBase, live: np.ndarray) -> TensorDictBase:
        """`cramp.policy.rollout.act_on_live` for this module: the network runs on the envs in
        ``live`` (bool ``[B]``) only; the others get zeros in the four keys it writes."""
        if live.all():
            return self.forward(tensordict)
        index = torch.from_numpy(np.flatnonzero(live))
        inputs = [value.index_select(0, index) for value in self._inputs(tensordict)]
        outputs = []
        for value in self._outputs(inputs):
            full = torch.zeros((tensordict.batch_size[0], *value.shape[1:]), dtype=value.dtype)
            full[index] = value
            outputs.append(full)
        return self._write(tensordict, outputs)


def fast_policy(policy: Any, approximate: bool | None = None) -> Any:
    """``policy`` with the fast module in its place where that is possible: a module made by
    `acting_policy` whose parameters are float32 on the CPU, and ``CRAMP_FAST_POLICY`` not 0.
    Anything else (plain callables, the greedy module, GPU networks) comes back unchanged.
    ``approximate`` (default: `fast_approximate`, i.e. ``CRAMP_FAST_POLICY=approx``) selects
    the network's opt-in approximate mode."""
    if isinstance(policy, FastActingPolicy) or not fast_enabled():
        return policy
    made = getattr(policy, "cramp_acting", None)
    if made is None:
        return policy
    modules, decoder = made
    if not InferenceNetwork.supports(modules):
        return policy
    if approximate is None:
        approximate = fast_approximate()
    return FastActingPolicy(modules, decoder, approximate=approximate)
