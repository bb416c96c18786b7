"""The curriculum as an env `InstanceSampler`, for collector worker processes (Paper III-G).

The `Curriculum` state machine stays in the learner process. A worker's env holds a
`CurriculumSampler`, which knows only the last *message* from the learner: the level, the
current ranges, the team-size range, ``resample_prob`` and the boost buffer as instance dicts
(`Curriculum.sampler_message`). The learner pushes a new message with `set_state` /
`update_from`, by rebuilding the workers' envs, or through a JSON file (`write_message` +
``message_path``), which every sampler re-reads when its modification time changes.

Mixed sizes: the env pads every map to the largest in its batch (padding behaves as off the
map), so envs of one batch may hold different sizes. ``per_batch_size=True`` instead gives all
envs of a sampler one size per message round, drawn from ``(seed, round)``.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from typing import Any

import numpy as np

from cramp.curriculum.schedule import MESSAGE_FORMAT, Curriculum, draw_params
from cramp.instances import Instance, random_instance

__all__ = ["CurriculumSampler", "read_message", "write_message"]

_FRESH_ATTEMPTS = 8
"""Fresh draws tried before giving up on a (size, density) that cannot hold the team."""

_MESSAGE_KEYS = (
    "format", "round", "level", "density_range", "size_range", "agent_range", "resample_prob",
    "buffer",
)  # fmt: skip


def write_message(path: str | os.PathLike[str], message: Mapping[str, Any]) -> None:
    """Write ``message`` to ``path`` as JSON atomically (temp file + rename), so a sampler
    polling the file never reads half of it."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".curriculum-", suffix=".json", dir=directory)
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(dict(message), handle)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_message(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a message written by `write_message`."""
    with open(path) as handle:
        message = json.load(handle)
    if not isinstance(message, dict):
        raise ValueError(f"{path}: a curriculum message must be a JSON object")
    return message


class CurriculumSampler:
    """`InstanceSampler` drawing from the curriculum's current ranges and boost buffer.

    Each ``sample`` call draws ``u`` from the env's generator; with ``u < resample_prob`` and a
    non-empty buffer (entries with ``num_agents`` agents, and of the shared size when
    ``per_batch_size``) it replays a uniformly chosen buffer entry, else it draws a fresh
    `random_instance` with size and density from the current ranges. ``last_draw[env_index]``
    is the buffer id replayed by that env's latest episode, or ``None`` for a fresh instance.
    """

    def __init__(
        self,
        curriculum: Curriculum | Mapping[str, Any],
        num_agents: int,
        *,
        per_batch_size: bool = False,
        seed: int = 0,
        message_path: str | os.PathLike[str] | None = None,
    ) -> None:
        if isinstance(num_agents, bool) or not isinstance(num_agents, (int, np.integer)):
            raise ValueError(f"num_agents must be an integer, got {num_agents!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        self.num_agents = int(num_agents)
        self.per_batch_size = bool(per_batch_size)
        self.seed = int(seed)
        self.message_path = None if message_path is None else os.fspath(message_path)
        self._message_mtime: int | None = None
        self.last_draw: dict[int, int | None] = {}
        if isinstance(curriculum, Curriculum):
            self.update_from(curriculum)
        else:
            self.set_state(curriculum)

    # -- messages ------------------------------------------------------------------------------
    def update_from(self, curriculum: Curriculum, round: int | None = None) -> None:
        """Take the learner's current state (same process: tests, the ``single`` collector)."""
        self.set_state(curriculum.sampler_message(round))

    def set_state(self, message: Mapping[str, Any]) -> None:
        """Adopt a `Curriculum.sampler_message`; raises ``ValueError`` naming what is wrong."""
        missing = [k for k in _MESSAGE_KEYS if k not in message]
        if missing:
            raise ValueError(f"curriculum message lacks key(s) {missing}")
        if message["format"] != MESSAGE_FORMAT:
            raise ValueError(
                f"curriculum message format {message['format']!r}, this version reads "
                f"{MESSAGE_FORMAT}"
            )
        lo, hi = (int(v) for v in message["agent_range"])
        if not lo <= self.num_agents <= hi:
            raise ValueError(
                f"sampler num_agents={self.num_agents} is outside the curriculum's "
                f"num_agents range [{lo}, {hi}]"
            )
        (s_lo, s_hi), (d_lo, d_hi) = message["size_range"], message["density_range"]
        self._message = {k: message[k] for k in _MESSAGE_KEYS}
        self.level = int(message["level"])
        self.round = int(message["round"])
        self.size_range = (int(s_lo), int(s_hi))
        self.density_range = (float(d_lo), float(d_hi))
        self.resample_prob = float(message["resample_prob"])
        self.shared_size: int | None = None
        if self.per_batch_size:
            stream = np.random.default_rng([self.seed, self.round])
            self.shared_size = int(stream.integers(self.size_range[0], self.size_range[1] + 1))
        pool: list[tuple[int, Instance]] = []
        for index, entry in enumerate(message["buffer"]):
            try:
                instance = Instance.from_dict(entry["instance"])
            except (KeyError, TypeError, ValueError) as err:
                raise ValueError(f"curriculum message buffer[{index}]: {err}") from err
            if instance.num_agents != self.num_agents:
                continue
            if self.shared_size is not None and instance.shape != (self.shared_size,) * 2:
                continue
            pool.append((int(entry["id"]), instance))
        self._pool = pool

    def message(self) -> dict[str, Any]:
        """The message this sampler currently follows."""
        return dict(self._message)

    def _poll(self) -> None:
        if self.message_path is None:
            return
        try:
            mtime = os.stat(self.message_path).st_mtime_ns
        except FileNotFoundError:
            return  # the learner has not written one yet: keep the current message
        if mtime != self._message_mtime:
            self.set_state(read_message(self.message_path))
            self._message_mtime = mtime

    # -- InstanceSampler -----------------------------------------------------------------------
    @property
    def pool_size(self) -> int:
        """Buffer entries this sampler can replay."""
        return len(self._pool)

    def sample(self, env_index: int, rng: np.random.Generator) -> Instance:
        """The next instance of env ``env_index`` (see the class docstring)."""
        self._poll()
        replay = rng.random() < self.resample_prob
        if replay and self._pool:
            entry_id, instance = self._pool[int(rng.integers(len(self._pool)))]
            self.last_draw[env_index] = entry_id
            return instance
        ranges = (self.density_range, self.size_range)
        failure: ValueError | None = None
        for _ in range(_FRESH_ATTEMPTS):
            size, density = draw_params(ranges, rng)
            if self.shared_size is not None:
                size = self.shared_size
            try:
                instance = random_instance(size, density, self.num_agents, rng)
            except ValueError as err:
                failure = err
                continue
            self.last_draw[env_index] = None
            return instance
        raise ValueError(
            f"curriculum level {self.level}: no {self.num_agents}-agent instance in "
            f"{_FRESH_ATTEMPTS} draws from sizes {self.size_range}, densities "
            f"{self.density_range} for env {env_index}; last error: {failure}"
        )

    # -- pickling (collector workers) ----------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        # Only plain types cross the process boundary; instances are rebuilt from their dicts.
        return {
            "message": self._message,
            "num_agents": self.num_agents,
            "per_batch_size": self.per_batch_size,
            "seed": self.seed,
            "message_path": self.message_path,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(  # type: ignore[misc]
            state["message"],
            state["num_agents"],
            per_batch_size=state["per_batch_size"],
            seed=state["seed"],
            message_path=state["message_path"],
        )
