"""MovingAI ``.map`` / ``.scen`` reading and writing (the MAPF benchmark file formats).

A ``.map`` is ``type <name>`` / ``height H`` / ``width W`` / ``map`` followed by H rows of W
characters; for 4-connected MAPF ``. G S`` are free and ``@ O T W`` blocked. A ``.scen`` is
``version 1`` followed by one agent a line, 9 tab-separated fields: bucket, map path, map width,
map height, start x, start y, goal x, goal y, optimal length. MovingAI's x is the column and y the
row; this module converts to (row, col) at the edge, so nothing else in cramp sees x/y.
The functions work on arrays; `cramp.instances.Instance` wraps them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from cramp.distances import bfs_distance_maps
from cramp.instances.errors import MapFormatError

__all__ = [
    "FREE_CHARS",
    "BLOCKED_CHARS",
    "Scenario",
    "read_map",
    "read_scen",
    "write_map",
    "write_scen",
]

FREE_CHARS = frozenset(".GS")
BLOCKED_CHARS = frozenset("@OTW")

_SCEN_FIELDS = (
    "bucket",
    "map path",
    "map width",
    "map height",
    "start_x",
    "start_y",
    "goal_x",
    "goal_y",
    "optimal length",
)
_INTEGER_FIELDS = (0, 2, 3, 4, 5, 6, 7)


@dataclass(frozen=True)
class Scenario:
    """The agents of a ``.scen`` file in cramp's (row, col) convention."""

    starts: np.ndarray  # int64[A, 2]
    goals: np.ndarray  # int64[A, 2]
    lines: tuple[int, ...]  # the 1-based file line of each agent, for error messages


def _read_lines(path: str | os.PathLike[str]) -> list[str]:
    """The file's lines without their ``\\n`` or ``\\r\\n`` ending (CRLF files are common)."""
    with open(path, "rb") as handle:
        data = handle.read()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise MapFormatError(
            path, f"not a UTF-8 text file ({error.reason} at byte {error.start})"
        ) from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return [line[:-1] if line.endswith("\r") else line for line in lines]


def _parse_dimension(path: str | os.PathLike[str], lines: list[str], index: int) -> tuple[str, int]:
    line = lines[index] if index < len(lines) else ""
    key, _, value = line.partition(" ")
    if key not in ("height", "width") or not value.strip().isdigit():
        raise MapFormatError(
            path,
            f"expected 'height <H>' or 'width <W>' in the header, got {line!r}",
            line=index + 1,
            column=1,
        )
    size = int(value)
    if size <= 0:
        raise MapFormatError(
            path, f"{key} must be positive, got {size}", line=index + 1, column=len(key) + 2
        )
    return key, size


def read_map(path: str | os.PathLike[str]) -> np.ndarray:
    """Parse a MovingAI ``.map`` into ``bool[H, W]`` (True = obstacle).

    Raises `MapFormatError` with the file, line and column of a wrong header, a row of the wrong
    length, a character that is not one of ``. G S @ O T W``, or a missing or extra row.
    """
    lines = _read_lines(path)
    first = lines[0] if lines else ""
    if not first.startswith("type "):
        raise MapFormatError(
            path, f"expected 'type <name>' on the first line, got {first!r}", line=1, column=1
        )
    sizes = dict([_parse_dimension(path, lines, 1), _parse_dimension(path, lines, 2)])
    if len(sizes) != 2:
        raise MapFormatError(
            path, "the header must give both 'height' and 'width'", line=3, column=1
        )
    height, width = sizes["height"], sizes["width"]
    if len(lines) < 4 or lines[3] != "map":
        got = lines[3] if len(lines) >= 4 else "end of file"
        raise MapFormatError(path, f"expected the line 'map', got {got!r}", line=4, column=1)
    rows = lines[4 : 4 + height]
    if len(rows) < height:
        raise MapFormatError(
            path, f"expected {height} map rows, found {len(rows)}", line=len(lines) + 1, column=1
        )
    extra = [i for i, line in enumerate(lines[4 + height :], start=5 + height) if line.strip()]
    if extra:
        raise MapFormatError(
            path, f"unexpected text after the {height} map rows", line=extra[0], column=1
        )
    grid = np.zeros((height, width), dtype=bool)
    for row_index, row in enumerate(rows):
        line_number = 5 + row_index
        if len(row) != width:
            raise MapFormatError(
                path,
                f"map row {row_index} has {len(row)} cells, expected width {width}",
                line=line_number,
                column=min(len(row), width) + 1,
            )
        for col_index, char in enumerate(row):
            if char in BLOCKED_CHARS:
                grid[row_index, col_index] = True
            elif char not in FREE_CHARS:
                raise MapFormatError(
                    path,
                    f"unknown map character {char!r} (free: . G S, blocked: @ O T W)",
                    line=line_number,
                    column=col_index + 1,
                )
    return grid


def _field_columns(fields: list[str]) -> list[int]:
    columns, column = [], 1
    for field in fields:
        columns.append(column)
        column += len(field) + 1
    return columns


def read_scen(
    path: str | os.PathLike[str],
    map_shape: tuple[int, int],
    num_agents: int | None = None,
) -> Scenario:
    """Parse the first ``num_agents`` agent lines (all if None) of a ``.scen`` for a map of
    ``map_shape`` (H, W).

    Raises `MapFormatError` (file, line, column) for a wrong header, a line without 9
    tab-separated fields, a non-integer field, a map size other than ``map_shape`` or a cell
    outside the map; ``ValueError`` if the file has fewer than ``num_agents`` agent lines.
    """
    if num_agents is not None and (
        isinstance(num_agents, bool) or int(num_agents) != num_agents or num_agents < 1
    ):
        raise ValueError(f"num_agents must be a positive integer or None, got {num_agents!r}")
    height, width = map_shape
    lines = _read_lines(path)
    header = lines[0].strip() if lines else ""
    if header not in ("version 1", "version 1.0"):
        raise MapFormatError(
            path, f"expected 'version 1' on the first line, got {header!r}", line=1, column=1
        )
    starts: list[tuple[int, int]] = []
    goals: list[tuple[int, int]] = []
    line_numbers: list[int] = []
    for line_number, line in enumerate(lines[1:], start=2):
        if num_agents is not None and len(starts) == num_agents:
            break
        if not line.strip():
            continue
        fields = line.split("\t")
        if len(fields) != len(_SCEN_FIELDS):
            raise MapFormatError(
                path,
                f"expected {len(_SCEN_FIELDS)} tab-separated fields ({', '.join(_SCEN_FIELDS)}), "
                f"got {len(fields)}",
                line=line_number,
                column=1,
            )
        columns = _field_columns(fields)
        values: dict[int, int] = {}
        for index in _INTEGER_FIELDS:
            try:
                values[index] = int(fields[index])
            except ValueError:
                raise MapFormatError(
                    path,
                    f"{_SCEN_FIELDS[index]} must be an integer, got {fields[index]!r}",
                    line=line_number,
                    column=columns[index],
                ) from None
        try:
            float(fields[8])
        except ValueError:
            raise MapFormatError(
                path,
                f"optimal length must be a number, got {fields[8]!r}",
                line=line_number,
                column=columns[8],
            ) from None
        for index, expected, name in ((2, width, "width"), (3, height, "height")):
            if values[index] != expected:
                raise MapFormatError(
                    path,
                    f"map {name} {values[index]} differs from the map file's {name} {expected}",
                    line=line_number,
                    column=columns[index],
                )
        for index, limit, name in (
            (4, width, "width"),
            (5, height, "height"),
            (6, width, "width"),
            (7, height, "height"),
        ):
            if not 0 <= values[index] < limit:
                raise MapFormatError(
                    path,
                    f"{_SCEN_FIELDS[index]}={values[index]} is outside the map ({name} {limit})",
                    line=line_number,
                    column=columns[index],
                )
        # x is the column, y the row.
        starts.append((values[5], values[4]))
        goals.append((values[7], values[6]))
        line_numbers.append(line_number)
    if num_agents is not None and len(starts) < num_agents:
        raise ValueError(
            f"{os.fspath(path)}: num_agents={num_agents} but the scenario has only "
            f"{len(starts)} agent lines"
        )
    return Scenario(
        starts=np.array(starts, dtype=np.int64).reshape(-1, 2),
        goals=np.array(goals, dtype=np.int64).reshape(-1, 2),
        lines=tuple(line_numbers),
    )


def write_map(path: str | os.PathLike[str], grid: np.ndarray) -> None:
    """Write ``grid`` (True = obstacle) as a MovingAI ``.map`` with ``@`` and ``.``."""
    height, width = grid.shape
    rows = ["".join("@" if blocked else "." for blocked in row) for row in grid.tolist()]
    text = f"type octile\nheight {height}\nwidth {width}\nmap\n" + "\n".join(rows) + "\n"
    with open(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(text)


def write_scen(
    path: str | os.PathLike[str],
    map_name: str,
    grid: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
) -> None:
    """Write agents as a ``.scen`` for the map ``map_name``: bucket 0, x = col, y = row, and the
    4-connected shortest-path length as the last field (not MovingAI's octile length)."""
    height, width = grid.shape
    distances = bfs_distance_maps(grid, np.asarray(starts, dtype=np.int64))
    lengths = distances[np.arange(len(starts)), goals[:, 0], goals[:, 1]]
    lines = ["version 1"]
    for (start_row, start_col), (goal_row, goal_col), length in zip(
        starts.tolist(), goals.tolist(), lengths.tolist(), strict=True
    ):
        lines.append(
            f"0\t{map_name}\t{width}\t{height}\t{start_col}\t{start_row}\t{goal_col}\t{goal_row}"
            f"\t{length}"
        )
    with open(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write("\n".join(lines) + "\n")
