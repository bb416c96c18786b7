"""The LSTM memory of each agent and the env transforms that carry its state (paper III-B).

TorchRL's ``LSTMModule`` is single-agent shaped: it folds every batch dim but the last (time)
and cannot read nested agent keys, and its own primer has no agent dim
(a known TorchRL limitation for multi-agent groups). ``GroupLSTM`` therefore runs the module on
the ``"agents"`` sub-tensordict, moving the agent dim out of the way of time in recurrent mode,
and the primer is built here by hand with the agent dim and ``reset_key="_reset"``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, InitTracker, TensorDictPrimer
from torchrl.modules import LSTMModule

from cramp.models.config import ModelConfig
from cramp.models.keys import AGENT_IS_INIT, FEATURES, GROUP, IS_INIT, MEMORY, STATE_C, STATE_H

__all__ = ["ExpandToAgents", "GroupLSTM", "make_primer", "policy_transforms"]


class ExpandToAgents(TensorDictModuleBase):
    """Broadcast the root episode-start flag ``is_init [*B, 1]`` to ``("agents","is_init")``.

    Episodes (and so LSTM resets) are per env, while the LSTM runs per agent. The agent count
    is read from the group's batch size, so one policy serves any number of agents.
    """

    def __init__(self) -> None:
        super().__init__()
        self.in_keys = [IS_INIT]
        self.out_keys = [AGENT_IS_INIT]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(IS_INIT, None)
        if is_init is None:
            raise KeyError(
                "ExpandToAgents: the tensordict has no root 'is_init'; the env needs the "
                "InitTracker transform (use cramp.models.policy_transforms)"
            )
        num_agents = tensordict.get(GROUP).batch_size[-1]
        lead = is_init.shape[:-1]
        tensordict.set(AGENT_IS_INIT, is_init.unsqueeze(-2).expand(*lead, num_agents, 1))
        return tensordict


class GroupLSTM(TensorDictModuleBase):
    """One shared ``LSTMModule`` applied to every agent's feature stream.

    Step mode (collection): input ``[*B, A]``; the state comes from
    ``("agents","recurrent_state_h"/"_c")`` and the next state is written under ``"next"``, where
    the collector picks it up for the following step. Recurrent mode (inside
    ``torchrl.modules.set_recurrent_mode(True)``, for losses and value estimators): input
    ``[*B, T, A]`` with time before agents, as the collector stacks it; each agent's sequence
    restarts from the stored state at t=0 and is reset wherever ``is_init`` is set.
    """

    def __init__(self, input_size: int, hidden_size: int, num_layers: int = 1) -> None:
        super().__init__()
        self.lstm = LSTMModule(
            input_size=input_size,
            hidden_size=hidden_size,
            num_layers=num_layers,
            in_keys=[FEATURES[1], STATE_H[1], STATE_C[1], "is_init"],
            out_keys=[MEMORY[1], ("next", STATE_H[1]), ("next", STATE_C[1])],
        )
        self.in_keys = [FEATURES, STATE_H, STATE_C, AGENT_IS_INIT]
        self.out_keys = [MEMORY, ("next", *STATE_H), ("next", *STATE_C)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        group = tensordict.get(GROUP)
        sub = group.select(FEATURES[1], STATE_H[1], STATE_C[1], "is_init", strict=False)
        recurrent = self.lstm.recurrent_mode
        if recurrent:
            if sub.ndim < 2:
                raise ValueError(
                    "GroupLSTM in recurrent mode needs a [*B, T] batch (time then agents), got "
                    f"agents batch {tuple(sub.batch_size)}"
                )
            # LSTMModule wants time as the last batch dim: [*B, T, A] -> [*B, A, T].
            sub = sub.transpose(-1, -2)
        out = self.lstm(sub)
        if recurrent:
            out = out.transpose(-1, -2)
        tensordict.set(MEMORY, out.get(MEMORY[1]))
        tensordict.set(("next", *STATE_H), out.get(("next", STATE_H[1])))
        tensordict.set(("next", *STATE_C), out.get(("next", STATE_C[1])))
        return tensordict


def make_primer(model_cfg: ModelConfig, num_agents: int) -> TensorDictPrimer:
    """Zero-initialised ``("agents","recurrent_state_h"/"_c")`` of shape ``[A, layers, hidden]``.

    ``reset_key="_reset"`` is required: the env has a root and a per-agent reset key, and the
    primer must follow the root one.
    """
    if num_agents < 1:
        raise ValueError(f"make_primer: num_agents must be >= 1, got {num_agents}")
    shape = (num_agents, model_cfg.lstm_layers, model_cfg.lstm_hidden)
    spec = Composite(
        {
            GROUP: Composite(
                {
                    STATE_H[1]: Unbounded(shape=shape, dtype=torch.float32),
                    STATE_C[1]: Unbounded(shape=shape, dtype=torch.float32),
                },
                shape=(num_agents,),
            )
        }
    )
    return TensorDictPrimer(spec, reset_key="_reset", expand_specs=True)


def policy_transforms(model_cfg: ModelConfig, num_agents: int) -> Compose:
    """The env transforms the policy needs: ``InitTracker`` (root ``is_init``) and the primer.

    Append them to the env (``TransformedEnv(env, policy_transforms(...))``) and build the
    collector with ``auto_register_policy_transforms=False`` (so they are not registered twice).
    """
    return Compose(InitTracker(), make_primer(model_cfg, num_agents))
