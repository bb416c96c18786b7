"""Tests for cramp.models: shapes, recurrence, masking, GNN equivariance, decentralisation."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import set_recurrent_mode

from cramp.models import ModelConfig, build_policy, make_primer, model_preset, policy_transforms
from cramp.models import keys as K
from cramp.models.graph import NeighbourGraphConv

# Small widths keep every test well under a second on one core.
TINY = ModelConfig(
    conv_channels=(4, 8),
    goal_embedding=4,
    feature_dim=16,
    lstm_hidden=16,
    gnn_dims=(8, 8),
    head_hidden=(16,),
)
VIEW_RADIUS = 4  # Chebyshev radius of the fake view, as a 10x10 window around the agent


def neighbour_tensors(
    positions: torch.Tensor, max_neighbours: int, radius: int = VIEW_RADIUS
) -> dict[str, torch.Tensor]:
    """Agents within ``radius`` of each ego, nearest first, padded: the env's neighbour keys."""
    *lead, num_agents, _ = positions.shape
    offset = positions.unsqueeze(-3) - positions.unsqueeze(-2)  # [*B, A(ego), A(other), 2]
    cheb = offset.abs().amax(-1)
    eye = torch.eye(num_agents, dtype=torch.bool).expand_as(cheb)
    in_view = (cheb <= radius) & ~eye
    dist = offset.float().norm(dim=-1).masked_fill(~in_view, float("inf"))
    order = dist.argsort(dim=-1, stable=True)[..., :max_neighbours]
    mask = torch.gather(in_view, -1, order)
    index = torch.where(mask, order, torch.full_like(order, -1))
    off = torch.gather(offset, -2, order.unsqueeze(-1).expand(*order.shape, 2))
    off = off * mask.unsqueeze(-1)
    weight = torch.where(mask, 1.0 / torch.gather(dist, -1, order).clamp_min(1.0), 0.0)
    return {
        "neighbor_index": index,
        "neighbor_offset": off,
        "neighbor_weight": weight,
        "neighbor_mask": mask,
    }


def random_agents_td(
    batch: tuple[int, ...],
    num_agents: int,
    size: int = 8,
    max_neighbours: int | None = None,
    seed: int = 0,
) -> TensorDict:
    """A tensordict with the env's observation keys and random content, batch ``[*batch]``."""
    g = torch.Generator().manual_seed(seed)
    n = num_agents - 1 if max_neighbours is None else max_neighbours
    cells = torch.rand(*batch, size * size, generator=g).argsort(-1)[..., :num_agents]
    positions = torch.stack([cells // size, cells % size], dim=-1)
    mask = torch.rand(*batch, num_agents, 5, generator=g) < 0.6
    mask[..., 0] = True
    agents = {
        "observation": (torch.rand(*batch, num_agents, 4, 10, 10, generator=g) < 0.3).to(
            torch.uint8
        ),
        "goal_vector": torch.randn(*batch, num_agents, 3, generator=g),
        "action_mask": mask,
        "position": positions,
        "blocking": (torch.rand(*batch, num_agents, 1, generator=g) < 0.2).float(),
        **neighbour_tensors(positions, n),
    }
    td = TensorDict(
        {
            "agents": TensorDict(agents, batch_size=(*batch, num_agents)),
            "is_init": torch.ones(*batch, 1, dtype=torch.bool),
        },
        batch_size=batch,
    )
    return td


class FakeGridEnv(EnvBase):
    """Stand-in for ``cramp.envs.make_env`` with the same keys, shapes and dtypes.

    Agents random-walk on an open ``size x size`` grid; env ``b`` ends its episodes every
    ``3 + b`` steps, so a rollout holds resets at different times in different rows.
    """

    def __init__(self, num_envs: int, num_agents: int, size: int = 8, seed: int = 0) -> None:
        super().__init__(batch_size=torch.Size([num_envs]))
        a, n = num_agents, num_agents - 1
        self.num_agents, self.size = a, size
        self.episode_len = torch.arange(num_envs) + 3
        self.full_observation_spec_unbatched = Composite(
            agents=Composite(
                observation=Bounded(0, 1, shape=(a, 4, 10, 10), dtype=torch.uint8),
                goal_vector=Unbounded(shape=(a, 3)),
                action_mask=Binary(n=5, shape=(a, 5), dtype=torch.bool),
                position=Unbounded(shape=(a, 2), dtype=torch.int64),
                blocking=Unbounded(shape=(a, 1)),
                neighbor_index=Unbounded(shape=(a, n), dtype=torch.int64),
                neighbor_offset=Unbounded(shape=(a, n, 2), dtype=torch.int64),
                neighbor_weight=Unbounded(shape=(a, n)),
                neighbor_mask=Binary(n=n, shape=(a, n), dtype=torch.bool),
                shape=(a,),
            ),
            step_count=Unbounded(shape=(1,), dtype=torch.int64),
        )
        self.full_action_spec_unbatched = Composite(
            agents=Composite(action=Categorical(5, shape=(a,)), shape=(a,))
        )
        self.full_reward_spec_unbatched = Composite(
            agents=Composite(reward=Unbounded(shape=(a, 1)), shape=(a,))
        )
        flag = lambda *s: Categorical(2, shape=s, dtype=torch.bool)  # noqa: E731
        self.full_done_spec_unbatched = Composite(
            done=flag(1),
            terminated=flag(1),
            truncated=flag(1),
            agents=Composite(done=flag(a, 1), terminated=flag(a, 1), shape=(a,)),
        )
        self.rng = torch.Generator().manual_seed(seed)
        self.positions = torch.zeros(num_envs, a, 2, dtype=torch.int64)
        self.steps = torch.zeros(num_envs, 1, dtype=torch.int64)

    def _observe(self) -> TensorDict:
        b, a = self.batch_size[0], self.num_agents
        mask = torch.rand(b, a, 5, generator=self.rng) < 0.6
        mask[..., 0] = True
        agents = TensorDict(
            {
                "observation": (torch.rand(b, a, 4, 10, 10, generator=self.rng) < 0.3).to(
                    torch.uint8
                ),
                "goal_vector": torch.randn(b, a, 3, generator=self.rng),
                "action_mask": mask,
                "position": self.positions.clone(),
                "blocking": torch.zeros(b, a, 1),
                **neighbour_tensors(self.positions, a - 1),
            },
            batch_size=(b, a),
        )
        return TensorDict({"agents": agents, "step_count": self.steps.clone()}, batch_size=(b,))

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDict:
        b, a, s = self.batch_size[0], self.num_agents, self.size
        rows = torch.ones(b, dtype=torch.bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            rows = tensordict.get("_reset").reshape(b)
        cells = torch.rand(b, s * s, generator=self.rng).argsort(-1)[:, :a]
        fresh = torch.stack([cells // s, cells % s], dim=-1)
        self.positions = torch.where(rows.view(b, 1, 1), fresh, self.positions)
        self.steps = torch.where(rows.view(b, 1), 0, self.steps)
        out = self._observe()
        out.update(self._flags(torch.zeros(b, 1, dtype=torch.bool)))
        return out

    def _flags(self, done: torch.Tensor) -> dict:
        a = self.num_agents
        per_agent = done.unsqueeze(-2).expand(-1, a, 1).clone()
        return {
            "done": done,
            "terminated": done.clone(),
            "truncated": torch.zeros_like(done),
            ("agents", "done"): per_agent,
            ("agents", "terminated"): per_agent.clone(),
        }

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        deltas = torch.tensor([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])
        moved = self.positions + deltas[tensordict.get(("agents", "action"))]
        self.positions = moved.clamp(0, self.size - 1)
        self.steps = self.steps + 1
        done = self.steps >= self.episode_len.view(-1, 1)
        out = self._observe()
        out.set(("agents", "reward"), -torch.ones(*self.batch_size, self.num_agents, 1))
        out.update(self._flags(done))
        return out

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.rng.manual_seed(seed)


def make_fake_env(cfg: ModelConfig, num_envs: int, num_agents: int, seed: int = 0):
    return TransformedEnv(
        FakeGridEnv(num_envs, num_agents, seed=seed), policy_transforms(cfg, num_agents)
    )


def real_env_or_fake(cfg: ModelConfig, num_envs: int, num_agents: int, max_steps: int):
    """``cramp.envs.make_env`` with the policy transforms; the fake env if it cannot be built."""
    try:
        from cramp.envs import make_env
    except ImportError:  # the env is developed in parallel; keep these tests runnable
        return make_fake_env(cfg, num_envs, num_agents)
    base = make_env(
        num_envs=num_envs, num_agents=num_agents, size=10, density=0.1, seed=3, max_steps=max_steps
    )
    return TransformedEnv(base, policy_transforms(cfg, num_agents))


# ---------------------------------------------------------------------------------- config


def test_presets_validate_and_have_paper_sizes():
    for name in ("default", "cramp", "no_gnn", "cramp_no_gnn"):
        model_preset(name).validate()
    paper = model_preset("cramp")
    assert (paper.feature_dim, paper.lstm_hidden, paper.gnn_dims[-1]) == (512, 512, 128)
    assert not model_preset("no_gnn").use_gnn and not model_preset("cramp_no_gnn").use_gnn


def test_invalid_config_lists_every_error():
    bad = ModelConfig(feature_dim=0, conv_channels=(8,), gnn_dims=(), lstm_hidden=-3)
    with pytest.raises(ValueError) as err:
        bad.validate()
    message = str(err.value)
    for field in ("feature_dim", "conv_channels", "gnn_dims", "lstm_hidden"):
        assert f"model.{field}" in message
    with pytest.raises(ValueError, match="unknown model preset"):
        model_preset("huge")


# ---------------------------------------------------------------------------------- shapes


@pytest.mark.parametrize("use_gnn", [True, False])
def test_output_shapes_and_dtypes(use_gnn):
    cfg = dataclasses.replace(TINY, use_gnn=use_gnn)
    m = build_policy(cfg, 4)
    td = random_agents_td((3,), 4)
    out = m.aux_heads(m.value_head(m.actor(m.trunk(td.clone()))))
    agents = out["agents"]
    assert agents["logits"].shape == (3, 4, 5) and agents["logits"].dtype == torch.float32
    assert agents["state_value"].shape == (3, 4, 1)
    assert agents["valid_logits"].shape == (3, 4, 5)
    assert agents["block_logits"].shape == (3, 4, 1)
    assert agents["action"].shape == (3, 4) and agents["action"].dtype == torch.int64
    assert agents["action_log_prob"].shape == (3, 4)
    assert out["next", "agents", "recurrent_state_h"].shape == (3, 4, 1, cfg.lstm_hidden)
    assert ("graph" in agents.keys()) == use_gnn
    # Sampled actions respect the mask (valid_actions_only=True).
    assert agents["action_mask"].gather(-1, agents["action"].unsqueeze(-1)).all()


def test_collection_policy_stores_only_selected_keys():
    m = build_policy(TINY, 4)
    td = random_agents_td((2,), 4)
    out = m.policy(td.clone())
    new = set(out.keys(True, True)) - set(td.keys(True, True))
    assert new == {
        K.ACTION,
        K.ACTION_LOG_PROB,
        ("next", *K.STATE_H),
        ("next", *K.STATE_C),
    }
    greedy = m.greedy_policy(td.clone())
    assert set(greedy.keys(True, True)) - set(td.keys(True, True)) == {
        K.ACTION,
        ("next", *K.STATE_H),
        ("next", *K.STATE_C),
    }


def test_primer_and_transforms_match_the_state_shape():
    cfg = dataclasses.replace(TINY, lstm_layers=2)
    env = make_fake_env(cfg, 2, 3)
    td = env.reset()
    assert td[K.STATE_H].shape == (2, 3, 2, cfg.lstm_hidden)
    assert td["is_init"].shape == (2, 1) and td["is_init"].all()
    assert make_primer(cfg, 3).reset_key == "_reset"
    out = build_policy(cfg, 3).policy(td)
    assert out[("next", *K.STATE_C)].shape == (2, 3, 2, cfg.lstm_hidden)
    with pytest.raises(ValueError, match="num_agents"):
        make_primer(cfg, 0)


def test_missing_init_tracker_is_reported():
    td = random_agents_td((2,), 3).exclude("is_init")
    with pytest.raises(KeyError, match="InitTracker"):
        build_policy(TINY, 3).policy(td)


# ---------------------------------------------------------------------------------- LSTM


def test_recurrent_log_probs_equal_collected_ones():
    """Paper III-B LSTM: state carried across steps, reset at is_init, exact in recurrent mode."""
    torch.manual_seed(0)
    m = build_policy(TINY, 4)
    env = real_env_or_fake(TINY, 3, 4, max_steps=5)
    with torch.no_grad():
        rollout = env.rollout(14, m.policy, break_when_any_done=False)
    is_init = rollout["is_init"].squeeze(-1)
    assert is_init[:, 1:].any(), "the rollout must contain episode starts after t=0"
    # Carried: inside an episode the input state at t is the output state of t-1; the primer
    # zeroes it at episode starts.
    h_in, h_out = rollout[K.STATE_H], rollout[("next", *K.STATE_H)]
    inside = ~is_init[:, 1:]
    torch.testing.assert_close(h_in[:, 1:][inside], h_out[:, :-1][inside], rtol=0, atol=0)
    assert h_in[:, 1:][inside].abs().sum() > 0
    assert (h_in[is_init] == 0).all()
    with torch.no_grad(), set_recurrent_mode(True):
        td = m.trunk(rollout.exclude(K.ACTION_LOG_PROB))
        log_prob = m.actor.get_dist(td).log_prob(td[K.ACTION])
    torch.testing.assert_close(log_prob, rollout[K.ACTION_LOG_PROB], rtol=0, atol=1e-5)


def test_episode_start_ignores_the_previous_state():
    m = build_policy(TINY, 3)
    td = random_agents_td((2,), 3)
    shape = (2, 3, 1, TINY.lstm_hidden)
    fresh = td.clone()
    stale = td.clone()
    stale.set(K.STATE_H, torch.randn(shape))
    stale.set(K.STATE_C, torch.randn(shape))
    with torch.no_grad():
        a, b = m.trunk(fresh), m.trunk(stale)
        torch.testing.assert_close(a[K.EMBEDDING], b[K.EMBEDDING])
        stale.set("is_init", torch.zeros(2, 1, dtype=torch.bool))
        c = m.trunk(stale)
    assert not torch.allclose(a[K.EMBEDDING], c[K.EMBEDDING])


# ---------------------------------------------------------------------------------- masking


def test_masked_logits_never_nan_and_pick_stay():
    m = build_policy(TINY, 4)
    td = random_agents_td((64,), 4)
    td[K.ACTION_MASK][:] = False
    td[K.ACTION_MASK][..., 0] = True  # only "stay" is valid
    head = m.actor.module[0].module
    with torch.no_grad():
        head.weight.mul_(1e4)  # extreme logits
        with set_exploration_type(ExplorationType.RANDOM):
            out = m.policy(td.clone())
        greedy = m.greedy_policy(td.clone())
        dist = m.actor.get_dist(m.trunk(td.clone()))
    assert (out[K.ACTION] == 0).all() and (greedy[K.ACTION] == 0).all()
    assert torch.isfinite(out[K.ACTION_LOG_PROB]).all()
    assert not torch.isnan(dist.log_prob(out[K.ACTION])).any()


def test_greedy_policy_is_argmax_in_any_exploration_mode():
    cfg = dataclasses.replace(TINY, greedy_valid_only=False)
    m = build_policy(cfg, 4)
    td = random_agents_td((8,), 4)
    with torch.no_grad():
        logits = m.actor.module[0](m.trunk(td.clone()))[K.LOGITS]
        with set_exploration_type(ExplorationType.RANDOM):
            greedy = m.greedy_policy(td.clone())
    torch.testing.assert_close(greedy[K.ACTION], logits.argmax(-1))
    masked = build_policy(TINY, 4)
    masked.network.load_state_dict(m.network.state_dict())
    with torch.no_grad():
        action = masked.greedy_policy(td.clone())[K.ACTION]
    expected = logits.masked_fill(~td[K.ACTION_MASK], float("-inf")).argmax(-1)
    torch.testing.assert_close(action, expected)


# ---------------------------------------------------------------------------------- GNN


def test_gnn_is_permutation_equivariant():
    """Permuting agents (and remapping neighbour indices) permutes every output (III-F)."""
    torch.manual_seed(1)
    m = build_policy(TINY, 6)
    td = random_agents_td((3,), 6, size=5, seed=4)
    assert td["agents", "neighbor_mask"].any(-1).all(), "every agent should see someone"
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    inverse = perm.argsort()
    permuted = td.clone()
    permuted["agents"] = td["agents"][:, perm]
    index = permuted["agents", "neighbor_index"]
    permuted["agents", "neighbor_index"] = torch.where(index >= 0, inverse[index.clamp_min(0)], -1)
    with torch.no_grad():
        a = m.aux_heads(m.value_head(m.trunk(td.clone())))
        b = m.aux_heads(m.value_head(m.trunk(permuted)))
    for key in (K.EMBEDDING, K.STATE_VALUE, K.VALID_LOGITS, K.BLOCK_LOGITS, ("agents", "graph")):
        torch.testing.assert_close(b[key], a[key][:, perm], rtol=1e-5, atol=1e-6)


def test_gnn_uses_the_neighbours_features():
    g = NeighbourGraphConv(4, (3,), hops=2)
    features = torch.randn(1, 3, 4)
    index = torch.tensor([[[1, -1], [0, -1], [-1, -1]]])
    offset = torch.tensor([[[[0, 2], [0, 0]], [[0, -2], [0, 0]], [[0, 0], [0, 0]]]])
    mask = index >= 0
    out = g(features, index, offset, mask)
    moved = features.clone()
    moved[0, 1] += 1.0
    changed = g(moved, index, offset, mask)
    assert not torch.allclose(out[0, 0], changed[0, 0])  # agent 1 is in agent 0's view
    torch.testing.assert_close(out[0, 2], changed[0, 2])  # agent 2 sees nobody
    with pytest.raises(ValueError, match="only 3 agents"):
        g(features, torch.full_like(index, 7), offset, torch.ones_like(mask))


def test_outputs_depend_only_on_agents_in_view():
    """Decentralisation: changing an agent outside the ego's view leaves the ego unchanged."""
    m = build_policy(TINY, 4)
    td = random_agents_td((1,), 4)
    # Agent 0 sees agent 1 only; agents 2 and 3 see each other.
    agents = td["agents"]
    agents["neighbor_index"] = torch.tensor([[[1, -1, -1], [0, -1, -1], [3, -1, -1], [2, -1, -1]]])
    agents["neighbor_mask"] = agents["neighbor_index"] >= 0
    td["is_init"] = torch.zeros(1, 1, dtype=torch.bool)  # mid-episode: the memory counts
    for key in (K.STATE_H, K.STATE_C):
        td[key] = torch.zeros(1, 4, 1, TINY.lstm_hidden)
    agents["neighbor_offset"] = torch.tensor(
        [
            [
                [[1, 1]] + [[0, 0]] * 2,
                [[-1, -1]] + [[0, 0]] * 2,
                [[0, 2]] + [[0, 0]] * 2,
                [[0, -2]] + [[0, 0]] * 2,
            ]
        ]
    )
    with torch.no_grad():
        base = m.aux_heads(m.value_head(m.trunk(td.clone())))
        far = td.clone()
        far["agents", "observation"][0, 3] = 1 - far["agents", "observation"][0, 3]
        far["agents", "goal_vector"][0, 3] += 5.0
        far[K.STATE_H][0, 3] += 1.0  # even its memory
        out_far = m.aux_heads(m.value_head(m.trunk(far)))
        near = td.clone()
        near["agents", "observation"][0, 1] = 1 - near["agents", "observation"][0, 1]
        out_near = m.aux_heads(m.value_head(m.trunk(near)))
    for key in (K.EMBEDDING, K.STATE_VALUE, K.VALID_LOGITS, K.BLOCK_LOGITS):
        torch.testing.assert_close(out_far[key][0, :2], base[key][0, :2], rtol=0, atol=0)
        assert not torch.allclose(out_far[key][0, 2:], base[key][0, 2:])
    assert not torch.allclose(out_near[K.EMBEDDING][0, 0], base[K.EMBEDDING][0, 0])


def test_no_gnn_ignores_other_agents_entirely():
    m = build_policy(dataclasses.replace(TINY, use_gnn=False), 3)
    td = random_agents_td((2,), 3)
    with torch.no_grad():
        base = m.trunk(td.clone())[K.EMBEDDING]
        other = td.clone()
        other["agents", "observation"][:, 1:] = 0
        changed = m.trunk(other)[K.EMBEDDING]
    torch.testing.assert_close(changed[:, 0], base[:, 0], rtol=0, atol=0)
    assert not any("convs" in name for name, _ in m.network.named_parameters())


def test_policy_pickles_for_worker_processes():
    """Collectors spawn workers and send them the policy by pickling."""
    import pickle

    m = build_policy(TINY, 3)
    td = random_agents_td((2,), 3)
    with torch.no_grad():
        m.greedy_policy(td.clone())  # fills the GNN's pair-template cache
        clone = pickle.loads(pickle.dumps(m))
        torch.testing.assert_close(
            clone.greedy_policy(td.clone())[K.ACTION], m.greedy_policy(td.clone())[K.ACTION]
        )
