"""Configuration of the grid-world environment and its reward (Paper III-A, III-B, III-E).

Both configs are plain dataclasses so Hydra (or any caller) can build them from a mapping; this
module itself never imports Hydra. ``validate()`` reports every invalid field in one
``ValueError`` so a bad config file is fixed in one round trip.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from cramp.contracts import COLLISION_SYSTEMS as _COLLISION_SYSTEM_CODES

__all__ = [
    "BLOCKING_MODES",
    "COLLISION_SYSTEMS",
    "HEURISTIC_CHANNELS",
    "OBSERVATION_CHANNELS",
    "REWARD_TERMS",
    "EnvConfig",
    "RewardConfig",
]

COLLISION_SYSTEMS = tuple(_COLLISION_SYSTEM_CODES)
"""``priority``: agents move one at a time in index order (PRIMAL, PICO); ``soft``: POGEMA's."""

BLOCKING_MODES = ("all", "on_goal", "off")
"""``all``: label every agent (the paper's wording); ``on_goal``: only agents on their goal after
the step (PRIMAL); ``off``: the label is always 0 and costs nothing."""

OBSERVATION_CHANNELS = 4
"""Channels of PRIMAL's observation (agents, own goal, visible agents' goals, obstacles)."""

HEURISTIC_CHANNELS = 4
"""Cost-to-go channels `EnvConfig.heuristic_channels` appends (one per move: up, down, left,
right; DHC's heuristic maps)."""

REWARD_TERMS = ("move", "collision", "stay", "team", "crowd", "blocking")
"""Names of the reward components (Paper III-E): the paper's reward vector R in its order, then
``blocking``, the penalty for hindering others that the paper's text names but R leaves out
(`RewardConfig.blocking`; appended last so the other terms keep their positions)."""


@dataclass
class RewardConfig:
    """Reward vector of Paper III-E; each term can be switched off for the ablations.

    ``move``: successful move; ``collision``: failed move (replaces the move cost, as PRIMAL);
    ``stay_off_goal`` / ``stay_on_goal``: action 0 away from / on the goal; ``team``: paid to every
    agent on the step all agents are on their goals; ``crowd``: magnitude of the crowd-aware term
    (``-crowd`` entering, ``+crowd`` leaving a zeta-crowded ``crowd_window`` x ``crowd_window``
    window), with ``zeta = min(zeta_max, zeta_base + A / (H*W*(1-d) - A))``.

    ``blocking``: magnitude (>= 0) of the blocking penalty. Paper III-E says agents "face
    penalties for hindering others" but gives no value and leaves the term out of R; PRIMAL pays
    ``BLOCKING_COST = -1``, hence the default 1.0. When ``blocking_enabled`` (default False:
    every reward is then exactly the paper's R), an agent whose blocking label (Paper III-B,
    labelled per `EnvConfig.blocking`) is 1 after the step gets ``-blocking``: once per step,
    however many agents it blocks. It needs labels, so ``EnvConfig.blocking`` must not be
    ``"off"``.
    """

    move: float = -0.3
    collision: float = -2.0
    stay_off_goal: float = -0.5
    stay_on_goal: float = 0.0
    team: float = 20.0
    crowd: float = 0.5
    crowd_window: int = 5
    zeta_base: float = 0.7
    zeta_max: float = 1.0
    blocking: float = 1.0
    move_enabled: bool = True
    collision_enabled: bool = True
    stay_enabled: bool = True
    team_enabled: bool = True
    crowd_enabled: bool = True
    blocking_enabled: bool = False

    def problems(self, prefix: str = "reward.") -> list[str]:
        """Every invalid field as one message each (empty when valid)."""
        out: list[str] = []
        for name in ("move", "collision", "stay_off_goal", "stay_on_goal", "team", "crowd",
                     "zeta_base", "zeta_max", "blocking"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                out.append(f"{prefix}{name} must be a number, got {value!r}")
            elif value != value or value in (float("inf"), float("-inf")):
                out.append(f"{prefix}{name} must be finite, got {value!r}")
            elif name == "blocking" and value < 0:
                # PRIMAL writes the cost as -1; here the sign is the term's, not the value's.
                out.append(
                    f"{prefix}blocking is the penalty's magnitude (a blocking agent gets "
                    f"-{prefix}blocking) and must be >= 0, got {value!r}"
                )
        window = self.crowd_window
        if isinstance(window, bool) or not isinstance(window, int) or window < 1 or window % 2 == 0:
            out.append(
                f"{prefix}crowd_window must be an odd integer >= 1 (the window is centred on the "
                f"agent), got {window!r}"
            )
        base, cap = self.zeta_base, self.zeta_max
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (base, cap)):
            if base > cap:
                out.append(f"{prefix}zeta_base ({base}) must not exceed {prefix}zeta_max ({cap})")
        for term in REWARD_TERMS:
            flag = getattr(self, f"{term}_enabled")
            if not isinstance(flag, bool):
                out.append(f"{prefix}{term}_enabled must be a bool, got {flag!r}")
        return out

    def validate(self) -> RewardConfig:
        """Raise one ``ValueError`` listing every invalid field; return ``self`` when valid."""
        _raise_if(self.problems(prefix=""), "RewardConfig")
        return self


@dataclass
class EnvConfig:
    """Rules of the grid world (Paper III-A; PRIMAL observation, validity and blocking).

    ``fov`` is the side of the square observation window; the agent sits at window cell
    ``(fov // 2, fov // 2)`` (rows ``r - fov//2 .. r - fov//2 + fov - 1``), so the default 10
    gives PRIMAL's window ``r-5 .. r+4``. ``max_neighbors`` caps the neighbour graph (Paper III-F).
    ``blocking`` (one of `BLOCKING_MODES`) chooses which agents get a blocking label;
    ``blocking_threshold`` is the detour length (steps) that makes an agent blocking. The
    labels are the blocking head's target and, with ``reward.blocking_enabled``, what the
    blocking penalty pays on (which then needs a mode other than ``"off"``).

    ``heuristic_channels`` (default False: PRIMAL's / the paper's observation) adds DHC's four
    cost-to-go channels: the observation becomes ``uint8[8, fov, fov]``, the four channels above
    unchanged, then channel ``4 + k`` for move k in (up, down, left, right) = 1 at the window
    cells (on the map, not an obstacle) from which move k shortens the BFS distance to the
    agent's own goal (the neighbour in that direction is free, on the map, and one step
    closer). The goal vector's magnitude is then divided by ``height + width`` of the agent's
    map (so it lies in [0, 1)); its direction components are unchanged. Off, the
    observation and the goal vector are exactly PRIMAL's. The network must be built for the
    channel count (`observation_channels`; ``ModelConfig.observation_channels``).
    """

    max_steps: int = 256
    collision_system: str = "priority"
    fov: int = 10
    max_neighbors: int = 8
    blocking: str = "all"
    blocking_threshold: int = 10
    heuristic_channels: bool = False
    reward: RewardConfig = field(default_factory=RewardConfig)

    @property
    def observation_channels(self) -> int:
        """Channels of the observation these rules produce: 4, or 8 with ``heuristic_channels``."""
        return OBSERVATION_CHANNELS + (HEURISTIC_CHANNELS if self.heuristic_channels else 0)

    def problems(self) -> list[str]:
        """Every invalid field as one message each (empty when valid)."""
        out: list[str] = []
        for name, low in (("max_steps", 1), ("fov", 1), ("max_neighbors", 1),
                          ("blocking_threshold", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                out.append(f"{name} must be an integer >= {low}, got {value!r}")
        if self.collision_system not in COLLISION_SYSTEMS:
            out.append(
                f"collision_system must be one of {COLLISION_SYSTEMS}, "
                f"got {self.collision_system!r}"
            )
        if self.blocking not in BLOCKING_MODES:
            out.append(f"blocking must be one of {BLOCKING_MODES}, got {self.blocking!r}")
        if not isinstance(self.heuristic_channels, bool):
            out.append(f"heuristic_channels must be a bool, got {self.heuristic_channels!r}")
        if isinstance(self.reward, RewardConfig):
            out.extend(self.reward.problems())
            if self.reward.blocking_enabled is True and self.blocking == "off":
                out.append(
                    "reward.blocking_enabled is true but blocking is 'off' (no blocking labels, "
                    "so the penalty would never be paid): set blocking to 'all' or 'on_goal', "
                    "or reward.blocking_enabled to false"
                )
        else:
            out.append(f"reward must be a RewardConfig, got {type(self.reward).__name__}")
        return out

    def validate(self) -> EnvConfig:
        """Raise one ``ValueError`` listing every invalid field; return ``self`` when valid."""
        _raise_if(self.problems(), "EnvConfig")
        return self

    def replace(self, **overrides: Any) -> EnvConfig:
        """A copy with ``overrides`` applied; ``reward`` may be a ``RewardConfig`` or a mapping of
        reward fields applied on top of the current reward config. Unknown names raise."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(
                f"unknown EnvConfig field(s) {unknown}; known fields: {sorted(known)}"
            )
        reward = overrides.pop("reward", self.reward)
        if isinstance(reward, Mapping):
            reward_known = {f.name for f in dataclasses.fields(RewardConfig)}
            bad = sorted(set(reward) - reward_known)
            if bad:
                raise ValueError(
                    f"unknown RewardConfig field(s) {bad}; known fields: {sorted(reward_known)}"
                )
            reward = dataclasses.replace(self.reward, **dict(reward))
        return dataclasses.replace(self, reward=reward, **overrides)


def _raise_if(problems: list[str], what: str) -> None:
    if problems:
        listing = "\n  - ".join(problems)
        raise ValueError(f"invalid {what} ({len(problems)} problem(s)):\n  - {listing}")
