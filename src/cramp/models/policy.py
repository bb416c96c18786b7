"""Assembly of the CRAMP actor-critic from its parts (paper III-B, III-F, Fig. 3).

``trunk``: observation encoder -> per-agent LSTM -> neighbour GNN -> FC layers, writing
``("agents","embedding")``. Every head reads that embedding, so the loss runs the trunk once and
all heads (actor, value, validity, blocking) share it with gradients.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torch.distributions import Categorical
from torchrl.data import Categorical as CategoricalSpec
from torchrl.data import TensorSpec
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from cramp.models import keys
from cramp.models.config import ModelConfig
from cramp.models.encoder import ObservationEncoder
from cramp.models.graph import NeighbourGraphConv
from cramp.models.heads import ConcatMLP, GreedyAction
from cramp.models.recurrent import ExpandToAgents, GroupLSTM

__all__ = ["CrampModules", "build_policy", "GRAPH"]

GRAPH = keys.agent_key("graph")  # mean GNN node signal, [*B, A, gnn_dims[-1]]


@dataclass
class CrampModules:
    """The modules of one CRAMP network; all share the parameters held by ``network``.

    Attributes:
        trunk: features -> ``("agents","embedding")`` (plus next recurrent state).
        actor: ``ProbabilisticActor`` from the embedding: ``logits``, ``action``,
            ``action_log_prob`` (head only; run after ``trunk``).
        value_head: embedding -> ``("agents","state_value")`` (head only).
        critic: ``trunk`` + ``value_head``, for the value estimator.
        aux_heads: embedding -> ``valid_logits`` (5) and ``block_logits`` (1).
        policy: collection policy, ``trunk`` + ``actor``; keeps only ``action``,
            ``action_log_prob`` and the next recurrent state.
        greedy_policy: evaluation policy, argmax of the logits (masked when
            ``greedy_valid_only``); keeps ``action`` and the next recurrent state.
        network: ``nn.ModuleDict`` of all parameters (``state_dict`` / optimiser).
        logits_head: embedding -> ``("agents","logits")`` (head only; the actor's module),
            for execution layers that decode the logits themselves (`cramp.policy`).
    """

    trunk: TensorDictSequential
    actor: ProbabilisticActor
    value_head: TensorDictModule
    critic: TensorDictSequential
    aux_heads: TensorDictSequential
    policy: TensorDictSequential
    greedy_policy: TensorDictSequential
    network: nn.ModuleDict
    logits_head: TensorDictModule


def _build_trunk(cfg: ModelConfig) -> tuple[TensorDictSequential, int]:
    encoder = TensorDictModule(
        ObservationEncoder(cfg.conv_channels, cfg.goal_embedding, cfg.feature_dim,
                           observation_channels=cfg.observation_channels),
        in_keys=[keys.OBSERVATION, keys.GOAL_VECTOR],
        out_keys=[keys.FEATURES],
    )
    parts: list[nn.Module] = [
        encoder,
        ExpandToAgents(),
        GroupLSTM(cfg.feature_dim, cfg.lstm_hidden, cfg.lstm_layers),
    ]
    body_in = [keys.MEMORY]
    if cfg.use_gnn:
        parts.append(
            TensorDictModule(
                NeighbourGraphConv(cfg.feature_dim, cfg.gnn_dims, cfg.gnn_hops),
                in_keys=[
                    keys.FEATURES,
                    keys.NEIGHBOR_INDEX,
                    keys.NEIGHBOR_OFFSET,
                    keys.NEIGHBOR_MASK,
                ],
                out_keys=[GRAPH],
            )
        )
        body_in.append(GRAPH)
    body = ConcatMLP(cfg.lstm_hidden + cfg.gnn_out_dim, cfg.head_hidden)
    parts.append(TensorDictModule(body, in_keys=body_in, out_keys=[keys.EMBEDDING]))
    return TensorDictSequential(*parts), body.out_features


def _next_state_keys() -> list[tuple[str, ...]]:
    return [("next", *keys.STATE_H), ("next", *keys.STATE_C)]


def build_policy(
    model_cfg: ModelConfig, num_agents: int, action_spec: TensorSpec | None = None
) -> CrampModules:
    """Build the CRAMP network for ``num_agents`` agents (paper Fig. 3).

    ``action_spec`` is the leaf spec of ``("agents","action")``; by default a 5-way categorical of
    shape ``[num_agents]``. The network itself does not depend on the agent count: only the
    spec and the env's primer do.
    """
    model_cfg.validate()
    if num_agents < 1:
        raise ValueError(f"build_policy: num_agents must be >= 1, got {num_agents}")
    if action_spec is None:
        action_spec = CategoricalSpec(keys.NUM_ACTIONS, shape=(num_agents,), dtype=torch.int64)

    trunk, width = _build_trunk(model_cfg)
    logits_head = TensorDictModule(
        nn.Linear(width, keys.NUM_ACTIONS), in_keys=[keys.EMBEDDING], out_keys=[keys.LOGITS]
    )
    if model_cfg.valid_actions_only:
        dist_keys = {"logits": keys.LOGITS, "mask": keys.ACTION_MASK}
        dist_class = MaskedCategorical
    else:
        dist_keys = {"logits": keys.LOGITS}
        dist_class = Categorical
    actor = ProbabilisticActor(
        logits_head,
        in_keys=dist_keys,
        out_keys=[keys.ACTION],
        distribution_class=dist_class,
        return_log_prob=True,
        log_prob_key=keys.ACTION_LOG_PROB,
        spec=action_spec,
    )
    value_head = TensorDictModule(
        nn.Linear(width, 1), in_keys=[keys.EMBEDDING], out_keys=[keys.STATE_VALUE]
    )
    aux_heads = TensorDictSequential(
        TensorDictModule(
            nn.Linear(width, keys.NUM_ACTIONS),
            in_keys=[keys.EMBEDDING],
            out_keys=[keys.VALID_LOGITS],
        ),
        TensorDictModule(
            nn.Linear(width, 1), in_keys=[keys.EMBEDDING], out_keys=[keys.BLOCK_LOGITS]
        ),
    )
    greedy_in = [keys.LOGITS, keys.ACTION_MASK] if model_cfg.greedy_valid_only else [keys.LOGITS]
    greedy_policy = TensorDictSequential(
        trunk,
        logits_head,
        TensorDictModule(
            GreedyAction(masked=model_cfg.greedy_valid_only),
            in_keys=greedy_in,
            out_keys=[keys.ACTION],
        ),
        selected_out_keys=[keys.ACTION, *_next_state_keys()],
    )
    policy = TensorDictSequential(
        trunk,
        actor,
        selected_out_keys=[keys.ACTION, keys.ACTION_LOG_PROB, *_next_state_keys()],
    )
    critic = TensorDictSequential(trunk, value_head)
    network = nn.ModuleDict(
        {"trunk": trunk, "actor": actor, "value_head": value_head, "aux_heads": aux_heads}
    )
    return CrampModules(
        trunk=trunk,
        actor=actor,
        value_head=value_head,
        critic=critic,
        aux_heads=aux_heads,
        policy=policy,
        greedy_policy=greedy_policy,
        network=network,
        logits_head=logits_head,
    )
