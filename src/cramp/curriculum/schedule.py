"""The boosted curriculum as a pure state machine (Paper III-G).

`Curriculum` lives in the learner process. It is fed one `record_episode` per finished episode
and decides (a) when the level sigma rises, (b) which instances enter the boost buffer. It draws
no random numbers itself: `sample_params` uses the caller's generator, so a run restored from
`state_dict` behaves identically given the same inputs. Collector workers never hold it; they
receive `sampler_message()` (see `cramp.curriculum.sampler`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from cramp.curriculum.config import CurriculumConfig, Ranges
from cramp.instances import Instance

__all__ = ["MESSAGE_FORMAT", "STATE_FORMAT", "Curriculum", "draw_params", "grow_patience"]

STATE_FORMAT = 1
"""Version of the `Curriculum.state_dict` layout."""

MESSAGE_FORMAT = 1
"""Version of the learner -> worker message layout (`Curriculum.sampler_message`)."""


def grow_patience(patience: int, growth: float) -> int:
    """``ceil(patience * growth)`` (Paper III-G: n <- 1.5 n), applied to the current integer n.

    The product is rounded to 9 decimals first so float noise (10 * 1.1 = 11.000000000000002)
    does not add an episode; with growth 1.5 the product is exact anyway.
    """
    return int(math.ceil(round(patience * growth, 9)))


def draw_params(ranges: Ranges, rng: np.random.Generator) -> tuple[int, float]:
    """``(size, density)``: size uniform over the integers ``s_lo..s_hi`` (inclusive), density
    uniform on ``[d_lo, d_hi)`` (Paper III-G: both re-sampled for every episode)."""
    (d_lo, d_hi), (s_lo, s_hi) = ranges
    size = int(rng.integers(s_lo, s_hi + 1))
    density = float(d_lo + (d_hi - d_lo) * rng.random())
    return size, density


class Curriculum:
    """Level, counters and boost buffer of the boosted curriculum (Paper III-G).

    Stagnation: once ``reward_window`` episodes have been recorded at the level, every episode
    computes the mean total reward of the last ``reward_window`` episodes. If it exceeds the
    best mean seen at this level by more than ``improvement_tolerance`` (the first full window
    always does), it becomes the best and the stagnation counter resets to 0; otherwise the
    counter grows by one. The level rises when the counter reaches ``patience`` or when
    ``max_episodes_per_level`` episodes were recorded at the level, whichever comes first.
    A rise clears the window, the best mean and both counters, and grows ``patience``.
    """

    def __init__(self, config: CurriculumConfig | None = None) -> None:
        self.config = (config if config is not None else CurriculumConfig()).validate()
        c = self.config
        self.level = 0
        self.patience = c.patience
        self.episodes_at_level = 0
        self.stagnant_episodes = 0
        self.best_mean_reward: float | None = None
        self.episodes_total = 0
        self.level_ups: list[dict[str, Any]] = []
        self._rewards: deque[float] = deque(maxlen=c.reward_window)
        # Recent episodes for the logged shares: (boosted, success).
        self._recent: deque[tuple[bool, bool]] = deque(maxlen=c.stats_window)
        # Boost buffer, oldest first; Instance -> {"id", "replays"} (content equality).
        self._buffer: dict[Instance, dict[str, int]] = {}
        self._next_id = 0

    # -- sampling ------------------------------------------------------------------------------
    def ranges(self) -> Ranges:
        """Current ``((d_lo, d_hi), (s_lo, s_hi))``."""
        return self.config.ranges(self.level)

    def sample_params(self, rng: np.random.Generator) -> tuple[int, float]:
        """``(size, density)`` for one fresh episode at the current level."""
        return draw_params(self.ranges(), rng)

    def sample_num_agents(self, rng: np.random.Generator) -> int:
        """A team size uniform over ``config.num_agents`` (a worker's envs share one count)."""
        lo, hi = self.config.agent_range
        return int(rng.integers(lo, hi + 1))

    # -- feedback ------------------------------------------------------------------------------
    def record_episode(
        self,
        total_reward: float,
        success: bool,
        instance: Instance | None = None,
        boosted: bool | None = None,
    ) -> bool:
        """Account for one finished episode; return whether the level rose.

        ``total_reward``: the episode's reward summed over steps and agents. ``success``: all
        agents on their goals. ``instance``: the episode's instance (needed to boost it).
        ``boosted``: whether it was a buffer replay; ``None`` decides by whether ``instance`` is
        in the buffer (an entry evicted meanwhile then counts as fresh).
        """
        total_reward = float(total_reward)
        if not math.isfinite(total_reward):
            raise ValueError(f"total_reward must be finite, got {total_reward!r}")
        success = bool(success)
        c = self.config
        if boosted is None:
            boosted = instance is not None and instance in self._buffer
        self.episodes_total += 1
        self.episodes_at_level += 1
        self._recent.append((bool(boosted), success))
        if c.boosting and instance is not None:
            self._update_buffer(instance, self._is_poor(total_reward, success), bool(boosted))
        self._rewards.append(total_reward)
        if len(self._rewards) == c.reward_window:
            mean = float(np.mean(np.asarray(self._rewards, dtype=np.float64)))
            if self.best_mean_reward is None or mean > self.best_mean_reward + (
                c.improvement_tolerance
            ):
                self.best_mean_reward = mean
                self.stagnant_episodes = 0
            else:
                self.stagnant_episodes += 1
        return self._maybe_level_up()

    def _is_poor(self, total_reward: float, success: bool) -> bool:
        """Poor performance (``poor_rule``); the reward test compares with the rewards recorded
        at this level before this episode and needs ``poor_min_history`` of them."""
        rule = self.config.poor_rule
        failed = not success
        low = False
        if rule != "failed" and len(self._rewards) >= self.config.poor_min_history:
            history = np.asarray(self._rewards, dtype=np.float64)
            low = total_reward < history.mean() - self.config.poor_reward_k * history.std()
        if rule == "failed":
            return failed
        if rule == "low_reward":
            return low
        return failed or low

    def _update_buffer(self, instance: Instance, poor: bool, boosted: bool) -> None:
        entry = self._buffer.get(instance)
        if entry is not None and boosted:
            entry["replays"] += 1
            # Solved well enough now, or replayed enough: make room for new hard instances.
            if not poor or entry["replays"] >= self.config.max_replays:
                del self._buffer[instance]
            return
        if poor and entry is None:
            if len(self._buffer) >= self.config.buffer_size:
                del self._buffer[next(iter(self._buffer))]  # evict the oldest
            self._buffer[instance] = {"id": self._next_id, "replays": 0}
            self._next_id += 1

    def _maybe_level_up(self) -> bool:
        c = self.config
        if c.kind == "fixed" or (c.max_level is not None and self.level >= c.max_level):
            return False
        if self.stagnant_episodes >= self.patience:
            reason = "stagnation"
        elif self.episodes_at_level >= c.max_episodes_per_level:
            reason = "episode_cap"
        else:
            return False
        self.level_ups.append(
            {"level": self.level + 1, "episode": self.episodes_total, "reason": reason}
        )
        self.level += 1
        self.patience = grow_patience(self.patience, c.patience_growth)
        self.episodes_at_level = 0
        self.stagnant_episodes = 0
        self.best_mean_reward = None
        self._rewards.clear()
        return True

    # -- logging -------------------------------------------------------------------------------
    @property
    def buffer(self) -> list[Instance]:
        """Boost buffer contents, oldest first."""
        return list(self._buffer)

    def stats(self) -> dict[str, float]:
        """Scalars for the logger. ``boosted_share`` / ``boosted_success``: share of replayed
        episodes and their success rate over the last ``stats_window`` episodes
        (``boosted_success`` is NaN while none was replayed)."""
        boosted = [ok for was_boosted, ok in self._recent if was_boosted]
        return {
            "level": float(self.level),
            "patience": float(self.patience),
            "episodes_at_level": float(self.episodes_at_level),
            "stagnant_episodes": float(self.stagnant_episodes),
            "episodes_total": float(self.episodes_total),
            "buffer_size": float(len(self._buffer)),
            "boosted_share": len(boosted) / len(self._recent) if self._recent else 0.0,
            "boosted_success": float(np.mean(boosted)) if boosted else float("nan"),
        }

    # -- worker message ------------------------------------------------------------------------
    def sampler_message(self, round: int | None = None) -> dict[str, Any]:
        """What a worker's `CurriculumSampler` needs, as plain types (pickle/JSON-able).

        ``round`` (default: episodes recorded so far) seeds the shared map size of
        ``per_batch_size`` samplers; pass the training iteration to get a new size per rollout.
        """
        (d_lo, d_hi), (s_lo, s_hi) = self.ranges()
        c = self.config
        return {
            "format": MESSAGE_FORMAT,
            "round": int(self.episodes_total if round is None else round),
            "level": self.level,
            "density_range": [d_lo, d_hi],
            "size_range": [s_lo, s_hi],
            "agent_range": list(c.agent_range),
            "resample_prob": float(c.resample_prob) if c.boosting else 0.0,
            "buffer": [
                {"id": e["id"], "instance": inst.to_dict()} for inst, e in self._buffer.items()
            ],
        }

    # -- checkpointing -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything that determines future behaviour, as JSON/YAML types."""
        return {
            "format": STATE_FORMAT,
            "config": self.config.to_dict(),
            "level": self.level,
            "patience": self.patience,
            "episodes_at_level": self.episodes_at_level,
            "stagnant_episodes": self.stagnant_episodes,
            "best_mean_reward": self.best_mean_reward,
            "episodes_total": self.episodes_total,
            "level_ups": [dict(u) for u in self.level_ups],
            "rewards": list(self._rewards),
            "recent": [[b, s] for b, s in self._recent],
            "buffer": [
                {"id": e["id"], "replays": e["replays"], "instance": inst.to_dict()}
                for inst, e in self._buffer.items()
            ],
            "next_id": self._next_id,
        }

    def load_state_dict(self, state: Mapping[str, Any], strict: bool = True) -> None:
        """Restore `state_dict` output. With ``strict`` the saved config must equal this one
        (the error names the differing fields); ``strict=False`` keeps this object's config,
        e.g. a resumed run with a raised ``max_level``."""
        missing = sorted(set(self.state_dict()) - set(state))
        if missing:
            raise ValueError(f"curriculum state lacks key(s) {missing}")
        if state["format"] != STATE_FORMAT:
            raise ValueError(
                f"curriculum state format {state['format']!r}, this version reads {STATE_FORMAT}"
            )
        current = self.config.to_dict()
        differing = sorted(k for k in current if state["config"].get(k) != current[k])
        if strict and differing:
            details = ", ".join(
                f"{k}: saved {state['config'].get(k)!r} vs {current[k]!r}" for k in differing
            )
            raise ValueError(f"curriculum config differs from the saved one ({details})")
        c = self.config
        self.level = int(state["level"])
        self.patience = int(state["patience"])
        self.episodes_at_level = int(state["episodes_at_level"])
        self.stagnant_episodes = int(state["stagnant_episodes"])
        best = state["best_mean_reward"]
        self.best_mean_reward = None if best is None else float(best)
        self.episodes_total = int(state["episodes_total"])
        self.level_ups = [dict(u) for u in state["level_ups"]]
        self._rewards = deque((float(r) for r in state["rewards"]), maxlen=c.reward_window)
        self._recent = deque(
            ((bool(b), bool(s)) for b, s in state["recent"]), maxlen=c.stats_window
        )
        self._buffer = {
            Instance.from_dict(e["instance"]): {"id": int(e["id"]), "replays": int(e["replays"])}
            for e in state["buffer"]
        }
        self._next_id = int(state["next_id"])
        while len(self._buffer) > c.buffer_size:  # a smaller buffer_size under strict=False
            del self._buffer[next(iter(self._buffer))]
