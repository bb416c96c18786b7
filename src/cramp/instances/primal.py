"""PRIMAL / PICO saved environments: ``[2, S, S]`` arrays, one per instance.

Layer 0 is the state: ``-1`` obstacle, ``0`` free, ``k`` (1..A) the start of agent k. Layer 1 holds
the goals: ``k`` marks agent k's goal, ``0`` elsewhere. Rows are the first index. PRIMAL writes them
as float64 ``.npy`` files (the PICO test sets of Paper IV-A, Table I); cramp's repacked sets stack
100 of them as int16 under the key ``instances`` of an ``.npz``. Agent id k becomes index k-1.
"""

from __future__ import annotations

import os

import numpy as np

from cramp.instances.errors import MapFormatError

__all__ = ["OBSTACLE_CODE", "decode_state", "encode_state", "load_npy", "load_npz_states"]

OBSTACLE_CODE = -1


def load_npy(path: str | os.PathLike[str]) -> np.ndarray:
    """Load one saved environment (no pickles), raising `MapFormatError` if it is not an array."""
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as error:
        if isinstance(error, FileNotFoundError):
            raise
        raise MapFormatError(path, f"not a .npy array file ({error})") from None
    if not isinstance(array, np.ndarray):
        raise MapFormatError(path, "expected a single .npy array, got an .npz archive")
    return array


def load_npz_states(path: str | os.PathLike[str]) -> np.ndarray:
    """Load the ``instances`` array ``[N, 2, S, S]`` of a repacked PICO set."""
    try:
        archive = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as error:
        if isinstance(error, FileNotFoundError):
            raise
        raise MapFormatError(path, f"not an .npz archive ({error})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise MapFormatError(path, "expected an .npz archive with an 'instances' array")
    with archive:
        if "instances" not in archive.files:
            raise MapFormatError(path, f"no 'instances' array (keys: {sorted(archive.files)})")
        states = archive["instances"]
    if states.ndim != 4 or states.shape[1] != 2:
        raise MapFormatError(path, f"'instances' must have shape [N, 2, S, S], got {states.shape}")
    return states


def decode_state(
    state: np.ndarray, path: str | os.PathLike[str], index: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a ``[2, H, W]`` state into ``(grid, starts, goals)``; agent id k -> row k-1.

    Raises `MapFormatError` naming the file (and ``index`` within a set) for a wrong shape, a
    non-integer or unknown code, or an agent id without exactly one start and one goal.
    """
    where = "" if index is None else f"instance {index}: "

    def fail(message: str) -> MapFormatError:
        return MapFormatError(path, where + message)

    if state.ndim != 3 or state.shape[0] != 2 or state.shape[1] == 0 or state.shape[2] == 0:
        raise fail(f"expected an array of shape [2, S, S], got {state.shape}")
    if not (np.issubdtype(state.dtype, np.integer) or np.issubdtype(state.dtype, np.floating)):
        raise fail(f"expected a numeric array, got dtype {state.dtype}")
    if np.issubdtype(state.dtype, np.floating):
        fractional = ~np.isfinite(state) | (state != np.round(state))
        if fractional.any():
            layer, row, col = (int(v) for v in np.argwhere(fractional)[0])
            raise fail(
                f"non-integer value {float(state[layer, row, col])!r} in layer {layer} at "
                f"(row={row}, col={col})"
            )
    codes = state.astype(np.int64)
    layout, goal_layer = codes[0], codes[1]
    for layer, values, lowest in ((0, layout, OBSTACLE_CODE), (1, goal_layer, 0)):
        bad = np.argwhere(values < lowest)
        if bad.size:
            row, col = (int(v) for v in bad[0])
            raise fail(
                f"unknown code {int(values[row, col])} in layer {layer} at (row={row}, col={col})"
            )
    num_agents = int(max(layout.max(), goal_layer.max()))
    if num_agents == 0:
        raise fail("no agents: layer 0 holds no start id and layer 1 no goal id")
    height, width = layout.shape
    cells = []
    for layer, values, what in ((0, layout, "start"), (1, goal_layer, "goal")):
        flat = np.flatnonzero(values > 0)
        ids = values.ravel()[flat]
        counts = np.bincount(ids, minlength=num_agents + 1)[1:]
        wrong = np.flatnonzero(counts != 1)
        if wrong.size:
            agent_id = int(wrong[0]) + 1
            raise fail(
                f"agent id {agent_id} (index {agent_id - 1}) has {int(counts[wrong[0]])} "
                f"{what} cells in layer {layer}, expected exactly 1"
            )
        points = np.empty((num_agents, 2), dtype=np.int64)
        points[ids - 1, 0] = flat // width
        points[ids - 1, 1] = flat % width
        cells.append(points)
    return layout == OBSTACLE_CODE, cells[0], cells[1]


def encode_state(grid: np.ndarray, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Build the float64 ``[2, H, W]`` PRIMAL state of an instance (agent index k -> id k+1)."""
    state = np.zeros((2, *grid.shape), dtype=np.float64)
    state[0][grid] = OBSTACLE_CODE
    ids = np.arange(1, len(starts) + 1, dtype=np.float64)
    state[0, starts[:, 0], starts[:, 1]] = ids
    state[1, goals[:, 0], goals[:, 1]] = ids
    return state
