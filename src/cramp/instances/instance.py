"""`Instance`: one MAPF problem (a grid, a start and a goal per agent), validated on construction.

Paper III-A: agents live on a 4-connected grid with static obstacles; each has a start and a goal,
starts are distinct, goals are distinct, and every goal is reachable from its agent's start.
An `Instance` enforces exactly that, so the simulator and the experts never see a broken problem.
Coordinates are ``(row, col)`` with row 0 at the top; agent ``k`` is the k-th row (0-based).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cramp.distances import connected_components
from cramp.instances import movingai, primal
from cramp.instances.errors import InstanceError

__all__ = ["Instance"]

_OBSTACLE_CHAR = "#"
_FREE_CHAR = "."


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.array(array, copy=True)
    array.flags.writeable = False
    return array


def _cell(point: np.ndarray) -> str:
    return f"(row={int(point[0])}, col={int(point[1])})"


def _check_grid(grid: Any) -> np.ndarray:
    array = np.asarray(grid)
    if array.ndim != 2:
        raise InstanceError(
            f"grid must be a 2-D bool array [H, W] (True = obstacle), got shape {array.shape}"
        )
    if array.dtype != np.bool_:
        raise InstanceError(
            f"grid must have dtype bool (True = obstacle), got {array.dtype}; "
            "convert it with grid.astype(bool)"
        )
    if array.size == 0:
        raise InstanceError(f"grid must have at least one cell, got shape {array.shape}")
    return array


def _check_points(points: Any, name: str) -> np.ndarray:
    array = np.asarray(points)
    if array.size == 0:
        raise InstanceError(f"an instance needs at least one agent, got 0 {name}")
    if array.ndim != 2 or array.shape[1] != 2:
        raise InstanceError(
            f"{name} must have shape [A, 2] (one (row, col) per agent), got {array.shape}"
        )
    if not np.issubdtype(array.dtype, np.integer):
        raise InstanceError(f"{name} must hold integer (row, col) cells, got dtype {array.dtype}")
    return array.astype(np.int64, copy=False)


def _check_on_free_cells(grid: np.ndarray, points: np.ndarray, name: str) -> None:
    height, width = grid.shape
    inside = (
        (points[:, 0] >= 0) & (points[:, 0] < height) & (points[:, 1] >= 0) & (points[:, 1] < width)
    )
    off = np.flatnonzero(~inside)
    if off.size:
        k = int(off[0])
        raise InstanceError(
            f"agent {k} {name} {_cell(points[k])} is off the {height}x{width} map",
            agent=k,
        )
    blocked = np.flatnonzero(grid[points[:, 0], points[:, 1]])
    if blocked.size:
        k = int(blocked[0])
        raise InstanceError(f"agent {k} {name} {_cell(points[k])} is on an obstacle", agent=k)


def _check_distinct(grid: np.ndarray, points: np.ndarray, name: str) -> None:
    flat = points[:, 0] * grid.shape[1] + points[:, 1]
    order = np.argsort(flat, kind="stable")
    repeated = np.flatnonzero(flat[order][1:] == flat[order][:-1])
    if repeated.size:
        first, second = sorted((int(order[repeated[0]]), int(order[repeated[0] + 1])))
        raise InstanceError(
            f"agents {first} and {second} share the {name} cell {_cell(points[first])}",
            agent=second,
        )


def _validate(grid: Any, starts: Any, goals: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    grid = _check_grid(grid)
    starts = _check_points(starts, "starts")
    goals = _check_points(goals, "goals")
    if len(starts) != len(goals):
        raise InstanceError(
            f"starts has {len(starts)} agents but goals has {len(goals)}; they must match"
        )
    _check_on_free_cells(grid, starts, "start")
    _check_on_free_cells(grid, goals, "goal")
    _check_distinct(grid, starts, "start")
    _check_distinct(grid, goals, "goal")
    labels = connected_components(grid)
    cut_off = np.flatnonzero(labels[starts[:, 0], starts[:, 1]] != labels[goals[:, 0], goals[:, 1]])
    if cut_off.size:
        k = int(cut_off[0])
        raise InstanceError(
            f"agent {k} goal {_cell(goals[k])} cannot be reached from its start {_cell(starts[k])}",
            agent=k,
        )
    return grid, starts, goals


class Instance:
    """A validated MAPF instance: ``grid`` bool[H, W] (True = obstacle), ``starts``/``goals``
    int64[A, 2] of (row, col). Paper III-A.

    The arrays are read-only copies, so an instance can be shared between environments safely.
    Construction raises `InstanceError` naming the agent and the cell for: wrong shapes or dtypes,
    zero agents, mismatched lengths, starts or goals off the map or on obstacles, two agents on
    one start (or one goal), and a goal outside its start's connected component.
    """

    __slots__ = ("_grid", "_starts", "_goals")

    def __init__(self, grid: Any, starts: Any, goals: Any) -> None:
        grid, starts, goals = _validate(grid, starts, goals)
        self._grid = _read_only(grid)
        self._starts = _read_only(starts)
        self._goals = _read_only(goals)

    @classmethod
    def _unchecked(cls, grid: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> Instance:
        """Wrap arrays that are valid by construction (the random generator), skipping checks.

        The generator runs at every environment reset, where the validation would cost more than
        the generation itself; its tests re-validate every output through `Instance`.
        """
        instance = cls.__new__(cls)
        grid.flags.writeable = False
        starts.flags.writeable = False
        goals.flags.writeable = False
        instance._grid = grid
        instance._starts = starts
        instance._goals = goals
        return instance

    # -- read-only views ----------------------------------------------------------------------
    @property
    def grid(self) -> np.ndarray:
        """bool[H, W], True = obstacle."""
        return self._grid

    @property
    def starts(self) -> np.ndarray:
        """int64[A, 2], agent k's start (row, col)."""
        return self._starts

    @property
    def goals(self) -> np.ndarray:
        """int64[A, 2], agent k's goal (row, col)."""
        return self._goals

    @property
    def num_agents(self) -> int:
        return int(self._starts.shape[0])

    @property
    def height(self) -> int:
        return int(self._grid.shape[0])

    @property
    def width(self) -> int:
        return int(self._grid.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def free_cells(self) -> int:
        """Number of cells that are not obstacles."""
        return int(self._grid.size - np.count_nonzero(self._grid))

    @property
    def obstacle_density(self) -> float:
        """Fraction of the grid's cells that are obstacles."""
        return float(np.count_nonzero(self._grid)) / self._grid.size

    # -- comparison ---------------------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Instance):
            return NotImplemented
        return (
            self._grid.shape == other._grid.shape
            and self._starts.shape == other._starts.shape
            and bool(np.array_equal(self._grid, other._grid))
            and bool(np.array_equal(self._starts, other._starts))
            and bool(np.array_equal(self._goals, other._goals))
        )

    def __hash__(self) -> int:
        return hash(
            (self._grid.shape, self._grid.tobytes(), self._starts.tobytes(), self._goals.tobytes())
        )

    def __repr__(self) -> str:
        return (
            f"Instance({self.height}x{self.width}, {self.num_agents} agents, "
            f"obstacle density {self.obstacle_density:.3f})"
        )

    # -- text drawing -------------------------------------------------------------------------
    def to_text(self) -> str:
        """Draw the instance as two panels, starts and goals: ``#`` obstacle, ``.`` free, and the
        0-based agent index on its start (left) and its goal (right)."""
        cell_width = len(str(self.num_agents - 1))
        base = np.where(self._grid, _OBSTACLE_CHAR, _FREE_CHAR).astype(f"<U{cell_width}")
        start_panel = base.copy()
        goal_panel = base.copy()
        ids = np.arange(self.num_agents).astype(str)
        start_panel[self._starts[:, 0], self._starts[:, 1]] = ids
        goal_panel[self._goals[:, 0], self._goals[:, 1]] = ids
        left_rows = [" ".join(c.rjust(cell_width) for c in row) for row in start_panel]
        right_rows = [" ".join(c.rjust(cell_width) for c in row) for row in goal_panel]
        panel_width = len(left_rows[0])
        lines = ["starts".ljust(panel_width) + "   goals"]
        lines += [
            left.ljust(panel_width) + "   " + right
            for left, right in zip(left_rows, right_rows, strict=True)
        ]
        return "\n".join(lines)

    # -- JSON-friendly dictionaries -----------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly dict: the grid as strings of ``#``/``.``, cells as [row, col] lists."""
        return {
            "height": self.height,
            "width": self.width,
            "grid": [
                "".join(_OBSTACLE_CHAR if blocked else _FREE_CHAR for blocked in row)
                for row in self._grid.tolist()
            ],
            "starts": self._starts.tolist(),
            "goals": self._goals.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Instance:
        """Inverse of `to_dict`; raises `InstanceError` naming a missing key or a bad grid row."""
        for key in ("grid", "starts", "goals"):
            if key not in data:
                raise InstanceError(f"instance dict has no {key!r} key (keys: {sorted(data)})")
        rows: Sequence[str] = data["grid"]
        if isinstance(rows, str) or not rows:
            raise InstanceError("instance dict 'grid' must be a non-empty list of row strings")
        width = len(rows[0])
        for index, row in enumerate(rows):
            if len(row) != width:
                raise InstanceError(
                    f"instance dict 'grid' row {index} has {len(row)} cells, row 0 has {width}"
                )
            unknown = set(row) - {_OBSTACLE_CHAR, _FREE_CHAR}
            if unknown:
                raise InstanceError(
                    f"instance dict 'grid' row {index} holds {sorted(unknown)}; "
                    f"only {_OBSTACLE_CHAR!r} and {_FREE_CHAR!r} are allowed"
                )
        grid = np.array([[c == _OBSTACLE_CHAR for c in row] for row in rows], dtype=bool)
        for key, size in (("height", grid.shape[0]), ("width", grid.shape[1])):
            if key in data and data[key] != size:
                raise InstanceError(f"instance dict says {key} {data[key]} but 'grid' has {size}")
        return cls(grid, np.asarray(data["starts"]), np.asarray(data["goals"]))

    # -- file formats -------------------------------------------------------------------------
    @classmethod
    def from_movingai(
        cls,
        map_path: str | os.PathLike[str],
        scen_path: str | os.PathLike[str],
        num_agents: int | None = None,
    ) -> Instance:
        """Read a MovingAI ``.map`` and the first ``num_agents`` lines (all if None) of a ``.scen``.

        Raises `MapFormatError` for malformed files and `InstanceError` (prefixed with the scen
        file and line) when the agents do not form a valid instance on that map.
        """
        grid = movingai.read_map(map_path)
        scenario = movingai.read_scen(scen_path, grid.shape, num_agents)
        try:
            return cls(grid, scenario.starts, scenario.goals)
        except InstanceError as error:
            where = os.fspath(scen_path)
            if error.agent is not None:
                where += f":{scenario.lines[error.agent]}"
            raise InstanceError(f"{where}: {error}", agent=error.agent) from None

    def to_movingai(
        self, map_path: str | os.PathLike[str], scen_path: str | os.PathLike[str]
    ) -> None:
        """Write the grid as a MovingAI ``.map`` and the agents as a ``.scen`` (one line each,
        whose last field is the 4-connected shortest-path length)."""
        movingai.write_map(map_path, self._grid)
        movingai.write_scen(
            scen_path, os.path.basename(os.fspath(map_path)), self._grid, self._starts, self._goals
        )

    @classmethod
    def from_primal_npy(cls, path: str | os.PathLike[str]) -> Instance:
        """Read one PRIMAL/PICO saved environment (``[2, S, S]`` ``.npy``), agent id k -> index
        k-1."""
        grid, starts, goals = primal.decode_state(primal.load_npy(path), path)
        try:
            return cls(grid, starts, goals)
        except InstanceError as error:
            raise InstanceError(f"{os.fspath(path)}: {error}", agent=error.agent) from None

    def to_primal_npy(self, path: str | os.PathLike[str]) -> None:
        """Save as a PRIMAL/PICO environment: float64 ``[2, H, W]``, agent index k -> id k+1."""
        np.save(path, primal.encode_state(self._grid, self._starts, self._goals))
