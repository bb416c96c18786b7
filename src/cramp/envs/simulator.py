"""Batched grid world: numpy + numba state of B envs with A agents each, no torch (Paper III-A).

`GridWorld` owns the state (maps, positions, goals, counters) and runs one joint step for all
envs: collision resolution (`rules.resolve_moves`), rewards (Paper III-E), observations, masks
and neighbour graph (`observe`), crowd density (`crowd`) and blocking labels (`blocking`; the
post-step labels are also what the optional blocking penalty pays on).

Every array it returns is freshly allocated (or a copy): TorchRL keeps each step's output, so
handing out views of buffers that the next step overwrites would corrupt collected data.

Maps of different sizes share one padded buffer ``[B, H, W]``; env b's map is
``obstacles[b, :heights[b], :widths[b]]`` and every kernel treats the rest as off the map.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from cramp.envs import rules
from cramp.envs.blocking import BlockingCache, blocking_labels
from cramp.envs.config import REWARD_TERMS, EnvConfig
from cramp.envs.crowd import crowd_density, crowd_zeta, window_free_cells
from cramp.envs.indexing import unsigned as _u
from cramp.envs.observe import crowd_window_fits, heuristic_table, observe_agents
from cramp.envs.samplers import InstanceSampler, env_rng

__all__ = ["GridWorld"]

# Outcome codes: MOVED, then the three collision kinds in counter order (agent, obstacle,
# out of bounds), consecutive from _FIRST_COLLISION.
_MOVED = rules.OUTCOME_MOVED
_FIRST_COLLISION = rules.OUTCOME_COLLISION_AGENT
assert (rules.OUTCOME_COLLISION_OBSTACLE, rules.OUTCOME_COLLISION_BOUNDS) == (
    _FIRST_COLLISION + 1,
    _FIRST_COLLISION + 2,
)


@numba.njit(cache=True, boundscheck=False)
def _move_occupancy(occupancy: np.ndarray, margin: int, old: np.ndarray, new: np.ndarray) -> None:
    """Update the padded agent-index map from ``old`` to ``new`` positions (all distinct)."""
    num_envs, num_agents = old.shape[0], old.shape[1]
    padded_height, padded_width = occupancy.shape[1], occupancy.shape[2]
    cells = occupancy.reshape(-1)
    old_flat = old.reshape(-1)
    new_flat = new.reshape(-1)
    for b in range(num_envs):
        base = b * padded_height * padded_width + margin * padded_width + margin
        first = 2 * b * num_agents
        for i in range(num_agents):
            at = first + 2 * i
            cells[_u(base + old_flat[_u(at)] * padded_width + old_flat[_u(at + 1)])] = -1
        for i in range(num_agents):
            at = first + 2 * i
            cells[_u(base + new_flat[_u(at)] * padded_width + new_flat[_u(at + 1)])] = i


@numba.njit(cache=True)
def _account_step(
    actions: np.ndarray,
    outcome: np.ndarray,
    positions: np.ndarray,
    goals: np.ndarray,
    density_before: np.ndarray,
    density_after: np.ndarray,
    zeta: np.ndarray,
    blocking: np.ndarray,
    weights: np.ndarray,
    enabled: np.ndarray,
    terms: np.ndarray,
    total: np.ndarray,
    collisions: np.ndarray,
    moved: np.ndarray,
    on_goal: np.ndarray,
    terminated: np.ndarray,
    episode_collisions: np.ndarray,
    episode_moves: np.ndarray,
) -> None:
    """Counters, flags and the reward vector of one step (Paper III-E), one pass per env.

    ``weights``: move, collision, stay off goal, stay on goal, team, crowd magnitude, blocking
    magnitude; ``terms[k]``: reward term k in `REWARD_TERMS` order (zero where the term is
    disabled). The crowd term is `crowd.crowd_reward` written out per agent; the blocking term
    is ``-weights[6]`` where ``blocking`` (the post-step labels ``[B, A]``) is 1.
    """
    for b in range(actions.shape[0]):
        all_on_goal = True
        for i in range(actions.shape[1]):
            here = positions[b, i, 0] == goals[b, i, 0] and positions[b, i, 1] == goals[b, i, 1]
            on_goal[b, i] = here
            all_on_goal = all_on_goal and here
        terminated[b] = all_on_goal
        for i in range(actions.shape[1]):
            code = outcome[b, i]
            if actions[b, i] != 0:
                episode_moves[b] += 1
            if code >= _FIRST_COLLISION:
                collisions[b, i, code - _FIRST_COLLISION] = 1
                episode_collisions[b, code - _FIRST_COLLISION] += 1
            is_moved = code == _MOVED
            moved[b, i] = is_moved
            move = weights[0] if is_moved else 0.0
            collision = weights[1] if code >= _FIRST_COLLISION else 0.0
            stay = 0.0
            if actions[b, i] == 0:
                stay = weights[3] if on_goal[b, i] else weights[2]
            team = weights[4] if all_on_goal else 0.0
            crowd = 0.0
            if is_moved:
                before = density_before[b, i]
                after = density_after[b, i]
                if before < zeta[b] <= after:
                    crowd = -weights[5]
                elif before >= zeta[b] > after:
                    crowd = weights[5]
            hinder = -weights[6] if blocking[b, i] > 0 else 0.0
            values = (move, collision, stay, team, crowd, hinder)
            acc = 0.0
            for k in range(6):
                if enabled[k]:
                    terms[k, b, i] = values[k]
                    acc += values[k]
            total[b, i] = acc


class GridWorld:
    """B independent MAPF episodes stepped together (Paper III-A).

    Args:
        num_envs: batch size B.
        num_agents: agents per env A (every instance the sampler returns must have A agents).
        config: the rules (`EnvConfig`); validated here.
        sampler: where episodes come from (`InstanceSampler`).
        seed: seed of the per-env random streams (`samplers.env_rng`).
    """

    def __init__(
        self,
        num_envs: int,
        num_agents: int,
        config: EnvConfig,
        sampler: InstanceSampler,
        seed: int = 0,
    ) -> None:
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or num_envs < 1
        ):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if (
            isinstance(num_agents, bool)
            or not isinstance(num_agents, (int, np.integer))
            or num_agents < 1
        ):
            raise ValueError(f"num_agents must be an integer >= 1, got {num_agents!r}")
        self.config = config.validate()
        self.num_envs = int(num_envs)
        self.num_agents = int(num_agents)
        self.sampler = sampler
        self.system = rules.collision_system_code(config.collision_system)
        b, a = self.num_envs, self.num_agents
        # Padding wide enough that no observation or crowd window needs a bounds check.
        self.margin = max(config.fov, config.reward.crowd_window)
        m = self.margin
        self.obstacles = np.ones((b, 1, 1), dtype=np.bool_)
        self.walls = np.ones((b, 1 + 2 * m, 1 + 2 * m), dtype=np.uint8)
        self.heights = np.ones(b, dtype=np.int64)
        self.widths = np.ones(b, dtype=np.int64)
        self.positions = np.zeros((b, a, 2), dtype=np.int64)
        self.goals = np.zeros((b, a, 2), dtype=np.int64)
        self.occupancy = np.full((b, 1 + 2 * m, 1 + 2 * m), -1, dtype=np.int32)
        self.prev_action = np.zeros((b, a), dtype=np.int64)
        self.step_count = np.zeros(b, dtype=np.int64)
        self.episode_collisions = np.zeros((b, 3), dtype=np.int64)
        self.episode_moves = np.zeros(b, dtype=np.int64)
        self.terminated = np.zeros(b, dtype=np.bool_)
        self.truncated = np.zeros(b, dtype=np.bool_)
        self.zeta = np.zeros(b, dtype=np.float64)
        # Crowd density of the last observed state (the "before" of the next crowd reward) and
        # of the state being observed now.
        self.density = np.zeros((b, a), dtype=np.float64)
        self.current_density = np.zeros((b, a), dtype=np.float64)
        self.blocking = np.zeros((b, a), dtype=np.float32)
        self.instances: list = [None] * b
        # Cost-to-go move bits of every agent at every cell (`observe.heuristic_table`), built
        # at reset when the rules ask for the heuristic channels; None otherwise.
        self.heuristic: np.ndarray | None = None
        reward = self.config.reward
        self._weights = np.array(
            [reward.move, reward.collision, reward.stay_off_goal, reward.stay_on_goal,
             reward.team, reward.crowd, reward.blocking], dtype=np.float64,
        )
        self._enabled = np.array(
            [getattr(reward, f"{name}_enabled") for name in REWARD_TERMS], dtype=np.bool_
        )
        self.crowd_free: np.ndarray | None = None
        # Goal-distance maps and last views of the blocking labeller (`blocking.BlockingCache`;
        # it notices new maps and goals itself, so an env that replays its instance keeps them).
        self._blocking_cache: BlockingCache | None = None
        self.seed(seed)

    # -- seeding -------------------------------------------------------------------------------
    def seed(self, seed: int) -> None:
        """Restart every env's random stream from ``(seed, env index)``."""
        self._seed = int(seed)
        self.rngs = [env_rng(self._seed, k) for k in range(self.num_envs)]

    # -- episode start ---------------------------------------------------------------------------
    def _ensure_capacity(self, height: int, width: int) -> None:
        """Grow the padded map buffers so a ``height`` x ``width`` map fits."""
        cur_h, cur_w = self.obstacles.shape[1:]
        if height <= cur_h and width <= cur_w:
            return
        new_h, new_w = max(cur_h, height), max(cur_w, width)
        m = self.margin
        obstacles = np.ones((self.num_envs, new_h, new_w), dtype=np.bool_)
        obstacles[:, :cur_h, :cur_w] = self.obstacles
        padded = (self.num_envs, new_h + 2 * m, new_w + 2 * m)
        walls = np.ones(padded, dtype=np.uint8)
        walls[:, : cur_h + 2 * m, : cur_w + 2 * m] = self.walls
        occupancy = np.full(padded, -1, dtype=np.int32)
        occupancy[:, : cur_h + 2 * m, : cur_w + 2 * m] = self.occupancy
        self.obstacles, self.walls, self.occupancy = obstacles, walls, occupancy

    def _load(self, b: int) -> None:
        instance = self.sampler.sample(b, self.rngs[b])
        if int(instance.num_agents) != self.num_agents:
            raise ValueError(
                f"the sampler returned an instance with {instance.num_agents} agents for env {b}; "
                f"this env was built for {self.num_agents}"
            )
        grid = np.asarray(instance.grid, dtype=np.bool_)
        height, width = grid.shape
        self._ensure_capacity(height, width)
        self.obstacles[b] = True
        self.obstacles[b, :height, :width] = grid
        self.heights[b] = height
        self.widths[b] = width
        self.positions[b] = np.asarray(instance.starts, dtype=np.int64)
        self.goals[b] = np.asarray(instance.goals, dtype=np.int64)
        m = self.margin
        self.walls[b] = 1
        self.walls[b, m : m + height, m : m + width] = grid
        self.occupancy[b] = -1
        self.occupancy[b, self.positions[b, :, 0] + m, self.positions[b, :, 1] + m] = np.arange(
            self.num_agents, dtype=np.int32
        )
        reward = self.config.reward
        # F = H*W*(1-d) with d the obstacle fraction is exactly the free-cell count.
        free_cells = float(height * width - np.count_nonzero(grid))
        self.zeta[b] = crowd_zeta(
            self.num_agents, np.array([free_cells]), reward.zeta_base, reward.zeta_max
        )[0]
        self.prev_action[b] = 0
        self.step_count[b] = 0
        self.episode_collisions[b] = 0
        self.episode_moves[b] = 0
        self.terminated[b] = False
        self.truncated[b] = False
        self.instances[b] = instance

    def reset(self, mask: np.ndarray | None = None) -> dict[str, Any]:
        """Start new episodes in the envs where ``mask`` (bool ``[B]``; all when None) is True.

        Returns the observation dict for the whole batch (the other envs' current state).
        """
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        mask = np.asarray(mask, dtype=np.bool_).reshape(-1)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset mask must have shape [{self.num_envs}], got {mask.shape}")
        shape_before = self.walls.shape
        for b in np.flatnonzero(mask):
            self._load(int(b))
        self._refresh_tables(mask if self.walls.shape == shape_before else None)
        out: dict[str, Any] = self._observe()  # plus the nested reward_terms
        self.density = self.current_density
        on_goal = (self.positions == self.goals).all(axis=-1)
        self._add_episode_fields(out, on_goal, mask)
        zeros = np.zeros((self.num_envs, self.num_agents), dtype=np.float32)
        out["reward_terms"] = {name: zeros.copy() for name in REWARD_TERMS}
        out["reward"] = zeros.copy()
        out["collisions"] = np.zeros((self.num_envs, self.num_agents, 3), dtype=np.int64)
        out["moved"] = np.zeros((self.num_envs, self.num_agents), dtype=np.bool_)
        return out

    def _refresh_tables(self, mask: np.ndarray | None) -> None:
        """Rebuild the per-episode tables (crowd-window free cells, the cost-to-go moves) for
        the envs in ``mask`` (all, and re-allocate, when None: the padded maps changed size)."""
        config = self.config
        if config.heuristic_channels:
            # Goals are fixed for an episode: one BFS per agent here, none per step.
            if mask is None or self.heuristic is None:
                self.heuristic = heuristic_table(self.obstacles, self.goals)
            else:
                heuristic_table(self.obstacles, self.goals, env_mask=mask, out=self.heuristic)
        window = config.reward.crowd_window
        if crowd_window_fits(window, config.fov):
            if mask is None or self.crowd_free is None:
                self.crowd_free = window_free_cells(self.walls, self.margin, window)
            else:
                window_free_cells(self.walls, self.margin, window, env_mask=mask,
                                  out=self.crowd_free)

    # -- one joint step --------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> dict[str, Any]:
        """Apply ``actions`` (int ``[B, A]``, 0 stay, 1 up, 2 down, 3 left, 4 right) to every env.

        Returns observations, per-term and total rewards, collisions, flags and counters.
        """
        actions = np.ascontiguousarray(actions, dtype=np.int64)
        if actions.shape != (self.num_envs, self.num_agents):
            raise ValueError(
                f"actions must have shape [B, A] = {(self.num_envs, self.num_agents)}, "
                f"got {actions.shape}"
            )
        old_positions = self.positions
        new_positions, outcome = rules.resolve_moves(
            old_positions, actions, self.obstacles, self.heights, self.widths, self.system
        )
        _move_occupancy(self.occupancy, self.margin, old_positions, new_positions)
        self.positions = new_positions
        self.prev_action = actions.copy()

        b, a = self.num_envs, self.num_agents
        terms = np.zeros((len(REWARD_TERMS), b, a), dtype=np.float32)
        total = np.zeros((b, a), dtype=np.float32)
        collisions = np.zeros((b, a, 3), dtype=np.int64)
        moved = np.zeros((b, a), dtype=np.bool_)
        on_goal = np.zeros((b, a), dtype=np.bool_)
        self.step_count += 1
        out: dict[str, Any] = self._observe()  # plus the nested reward_terms
        after = self.current_density
        # The post-step labels come first: the blocking penalty is paid on them.
        blocking = self._label_blocking(None, None)
        _account_step(
            actions, outcome, self.positions, self.goals, self.density, after, self.zeta,
            blocking, self._weights, self._enabled, terms, total, collisions, moved, on_goal,
            self.terminated, self.episode_collisions, self.episode_moves,
        )
        self.density = after
        self.truncated = (self.step_count >= self.config.max_steps) & ~self.terminated
        self._add_episode_fields(out, on_goal, None, blocking)
        out["reward_terms"] = {name: terms[k] for k, name in enumerate(REWARD_TERMS)}
        out["reward"] = total
        out["collisions"] = collisions
        out["moved"] = moved
        return out

    # -- outputs ---------------------------------------------------------------------------------
    def _observe(self) -> dict[str, np.ndarray]:
        """Observations, masks, neighbour graph and crowd density of the current state."""
        config = self.config
        window = config.reward.crowd_window
        scale = None
        if config.heuristic_channels:
            # With the cost-to-go channels the goal distance is normalised by the map's size.
            scale = (self.heights + self.widths).astype(np.float64)
        out = observe_agents(
            self.walls, self.occupancy, self.margin, self.positions, self.goals,
            self.prev_action, config.fov, config.max_neighbors, None,
            self.crowd_free, window if self.crowd_free is not None else 0,
            self.heuristic, scale,
        )
        density = out.pop("crowd_density", None)
        if density is None:  # crowd window wider than the view: count it separately
            density = crowd_density(
                self.walls, self.occupancy, self.margin, self.positions, window
            )
        self.current_density = density
        out["crowd_density"] = density.astype(np.float32)
        out["position"] = self.positions.copy()
        out["goal"] = self.goals.copy()
        return out

    def _add_episode_fields(
        self,
        out: dict[str, object],
        on_goal: np.ndarray,
        mask: np.ndarray | None,
        blocking: np.ndarray | None = None,
    ) -> None:
        """The fields reset and step share: goal flags, blocking labels (``blocking`` when the
        caller already has them), counters and flags (fresh copies: TorchRL keeps every
        output)."""
        out["on_goal"] = on_goal
        out["blocking"] = self._label_blocking(on_goal, mask) if blocking is None else blocking
        out["step_count"] = self.step_count.copy()
        out["episode_collisions"] = self.episode_collisions.copy()
        out["episode_moves"] = self.episode_moves.copy()
        out["terminated"] = self.terminated.copy()
        out["truncated"] = self.truncated.copy()
        out["done"] = self.terminated | self.truncated

    def _label_blocking(self, on_goal: np.ndarray | None, envs: np.ndarray | None) -> np.ndarray:
        """Blocking labels of the current state (Paper III-B); ``on_goal`` (bool ``[B, A]``;
        read off the positions when None) matters only in ``"on_goal"`` mode; ``envs`` (bool
        ``[B]``) limits the work to those envs, the others keep their last label. Returns a
        fresh copy."""
        config = self.config
        shape = (self.num_envs, self.num_agents)
        if config.blocking == "off":
            return np.zeros(shape, dtype=np.float32)
        if config.blocking != "on_goal":
            egos = np.ones(shape, dtype=np.bool_)
        elif on_goal is None:
            # (Two compares beat ``.all(axis=-1)`` over a length-2 axis by 6x.)
            positions, goals = self.positions, self.goals
            egos = (positions[..., 0] == goals[..., 0]) & (positions[..., 1] == goals[..., 1])
        else:
            egos = on_goal
        if envs is not None:
            egos = egos & envs[:, None]
        cache = self._blocking_cache
        if cache is None or cache.shape[2:] != self.obstacles.shape[1:]:
            cache = self._blocking_cache = BlockingCache(
                self.num_envs, self.num_agents, *self.obstacles.shape[1:]
            )
        labels = blocking_labels(
            self.obstacles, self.heights, self.widths, self.positions, self.goals,
            self.occupancy, self.margin, config.fov, config.blocking_threshold, egos, cache,
        )
        if envs is not None:
            labels = np.where(envs[:, None], labels, self.blocking)
        self.blocking = labels
        return labels.copy()
