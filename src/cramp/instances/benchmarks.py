"""The benchmark sets shipped in ``cramp/data/benchmarks`` (evaluation only; never train on them).

- ``pico/``: the PICO test sets the paper evaluates on (Paper IV-A, Table I; Fig. 5; Table II),
  31 sets of 100 instances, listed in ``pico/index.json``.
- ``pogema-random/``: the POGEMA benchmark's random-map MAPF set, 128 maps x 6 agent counts,
  as MovingAI ``.map``/``.scen`` files.
"""

from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path
from typing import Any, cast

from cramp.instances import movingai, primal
from cramp.instances.errors import InstanceError
from cramp.instances.instance import Instance

__all__ = [
    "benchmark_dir",
    "load_pico_index",
    "load_pico_set",
    "load_pogema_random",
    "pico_set_path",
    "POGEMA_AGENT_COUNTS",
]

POGEMA_AGENT_COUNTS = (8, 16, 24, 32, 48, 64)


def benchmark_dir() -> Path:
    """The directory of the shipped benchmark data (``cramp/data/benchmarks``)."""
    # cramp is installed as files on disk, so the Traversable is a filesystem path.
    data = cast("os.PathLike[str]", resources.files("cramp").joinpath("data", "benchmarks"))
    return Path(os.fspath(data))


def load_pico_index() -> list[dict[str, Any]]:
    """The entries of ``pico/index.json``: file, agents, size, density, instances, ..."""
    with open(benchmark_dir() / "pico" / "index.json", encoding="utf-8") as handle:
        return json.load(handle)


def pico_set_path(name_or_path: str | os.PathLike[str]) -> Path:
    """Resolve a PICO set: an existing file path, or a shipped set's name such as
    ``"8_agents_20_size_0.1_density"`` (with or without ``.npz``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    name = path.name if path.name.endswith(".npz") else path.name + ".npz"
    shipped = benchmark_dir() / "pico" / name
    if str(path.parent) == "." and shipped.is_file():
        return shipped
    names = sorted(entry["file"].removesuffix(".npz") for entry in load_pico_index())
    raise FileNotFoundError(
        f"no PICO set file {os.fspath(name_or_path)!r}; shipped sets: {', '.join(names)}"
    )


def load_pico_set(name_or_path: str | os.PathLike[str]) -> list[Instance]:
    """Load a PICO ``.npz`` set (key ``instances``, ``[N, 2, S, S]``) as N instances.

    Accepts a file path or a shipped set's name. Errors name the file and the instance index.
    """
    path = pico_set_path(name_or_path)
    states = primal.load_npz_states(path)
    instances = []
    for index, state in enumerate(states):
        grid, starts, goals = primal.decode_state(state, path, index)
        try:
            instances.append(Instance(grid, starts, goals))
        except InstanceError as error:
            raise InstanceError(
                f"{os.fspath(path)}: instance {index}: {error}", agent=error.agent
            ) from None
    return instances


def load_pogema_random(num_agents: int | None = None) -> list[tuple[str, int, Instance]]:
    """Load the POGEMA random-map set as ``(map name, agents, instance)``, sorted by agent count
    then map name; ``num_agents`` (one of 8, 16, 24, 32, 48, 64) keeps one agent count."""
    counts: tuple[int, ...]
    if num_agents is None:
        counts = POGEMA_AGENT_COUNTS
    elif num_agents in POGEMA_AGENT_COUNTS:
        counts = (int(num_agents),)
    else:
        raise ValueError(
            f"num_agents must be None or one of {POGEMA_AGENT_COUNTS}, got {num_agents!r}"
        )
    root = benchmark_dir() / "pogema-random"
    grids: dict[str, Any] = {}
    result = []
    for count in counts:
        for scen_path in sorted((root / "scen" / f"{count:02d}-agents").glob("*.scen")):
            map_name = scen_path.stem
            map_path = root / "maps" / f"{map_name}.map"
            if map_name not in grids:
                grids[map_name] = movingai.read_map(map_path)
            grid = grids[map_name]
            scenario = movingai.read_scen(scen_path, grid.shape)
            try:
                instance = Instance(grid, scenario.starts, scenario.goals)
            except InstanceError as error:
                line = "" if error.agent is None else f":{scenario.lines[error.agent]}"
                raise InstanceError(f"{scen_path}{line}: {error}", agent=error.agent) from None
            result.append((map_name, count, instance))
    return result
