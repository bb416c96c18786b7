"""Evaluation suites and the protocol each one runs under (Paper IV-A; PRIMAL/PICO's tester).

A suite is a list of `InstanceSet`: instances with one agent count, the step cap and the
collision system they are played with. The protocol:

* ``table1``: the 16 PICO 20x20 sets (densities 0/0.1/0.2/0.3 x 8/16/32/64 agents x 100),
  ``priority`` collisions, 256 steps (Paper Table I; PICO's tester).
* ``large``: the 40x40 and 80x80 sets at density 0.3 with 4-64 agents (Paper Fig. 5), PRIMAL's
  cap rule (`primal_step_cap`): 256 steps on 40x40, 384 on 80x80.
* ``ablation``: the 80x80 sets at density 0.1 (Paper Table II) with a 1024-step cap: the
  paper's Table II reports mean makespans up to 913 steps, which no episode capped at PRIMAL's
  384 could produce, so the paper's cap there was larger than 913; 1024 is the smallest round
  cap consistent with it.
* ``movingai``: every ``.scen`` in a folder with its ``.map``, first N agents, PRIMAL's cap rule.
* ``random``: seeded random instances (`cramp.instances.random_instance`), PRIMAL's cap rule.
* ``pogema_random``: the POGEMA benchmark's 768 instances under its own protocol: ``soft``
  collisions, 128 steps.

`build_suite` applies the overrides ``max_steps`` / ``collision_system`` (None: protocol) and
``limit`` (the first N instances of every set).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from cramp.contracts import COLLISION_SYSTEMS
from cramp.instances import (
    Instance,
    load_pico_index,
    load_pico_set,
    load_pogema_random,
    random_instance,
)
from cramp.instances.benchmarks import POGEMA_AGENT_COUNTS

__all__ = [
    "SUITES",
    "InstanceSet",
    "build_suite",
    "movingai_sets",
    "pico_sets",
    "pogema_sets",
    "primal_step_cap",
    "random_sets",
]

SUITES = ("table1", "large", "ablation", "movingai", "random", "pogema_random")

TABLE1_CAP = 256
ABLATION_CAP = 1024
POGEMA_CAP = 128


def primal_step_cap(size: int) -> int:
    """PRIMAL's test cap: 256 steps, +128 for maps of side >= 80, +128 more for >= 160."""
    return 256 + 128 * int(size >= 80) + 128 * int(size >= 160)


@dataclass
class InstanceSet:
    """Instances played under one protocol; every instance has ``num_agents`` agents.

    ``ids`` name the instances in the outputs (PICO: the index in the set file; POGEMA: the map
    name). ``size`` and ``density`` describe the set (nominal values for the shipped sets).
    """

    suite: str
    name: str
    num_agents: int
    size: int
    density: float
    max_steps: int
    collision_system: str
    instances: list[Instance]
    ids: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.ids:
            self.ids = [str(k) for k in range(len(self.instances))]
        if len(self.ids) != len(self.instances):
            raise ValueError(
                f"set {self.name!r}: {len(self.ids)} ids for {len(self.instances)} instances"
            )
        counts = {inst.num_agents for inst in self.instances}
        if counts and counts != {self.num_agents}:
            raise ValueError(
                f"set {self.name!r}: instances with {sorted(counts)} agents, expected "
                f"{self.num_agents} in every instance"
            )

    def head(self, limit: int | None) -> InstanceSet:
        """The first ``limit`` instances (all when None)."""
        if limit is None:
            return self
        return replace(self, instances=self.instances[:limit], ids=self.ids[:limit])


def pico_sets(suite: str, size: int, densities: Sequence[float]) -> list[InstanceSet]:
    """The shipped PICO sets of one map ``size`` at the given densities, sorted by agents then
    density."""
    cap = TABLE1_CAP if suite == "table1" else ABLATION_CAP if suite == "ablation" else (
        primal_step_cap(size)
    )
    wanted = [float(d) for d in densities]
    entries = [
        e for e in load_pico_index()
        if int(e["size"]) == size and any(abs(float(e["density"]) - d) < 1e-9 for d in wanted)
    ]
    entries.sort(key=lambda e: (int(e["agents"]), float(e["density"])))
    return [
        InstanceSet(
            suite=suite,
            name=e["file"].removesuffix(".npz"),
            num_agents=int(e["agents"]),
            size=size,
            density=float(e["density"]),
            max_steps=cap,
            collision_system="priority",
            instances=load_pico_set(e["file"]),
        )
        for e in entries
    ]


def pogema_sets(agent_counts: Sequence[int] | None = None) -> list[InstanceSet]:
    """The POGEMA random-map benchmark, one set per agent count (``soft``, 128 steps)."""
    sets = []
    for count in agent_counts or POGEMA_AGENT_COUNTS:
        rows = load_pogema_random(int(count))
        sets.append(
            InstanceSet(
                suite="pogema_random",
                name=f"pogema_random_{int(count)}_agents",
                num_agents=int(count),
                size=max(max(inst.shape) for _, _, inst in rows),
                density=float(np.mean([inst.obstacle_density for _, _, inst in rows])),
                max_steps=POGEMA_CAP,
                collision_system="soft",
                instances=[inst for _, _, inst in rows],
                ids=[name for name, _, _ in rows],
            )
        )
    return sets


def _scen_map_name(scen_path: Path) -> str:
    """The map file named by the first agent line of a MovingAI ``.scen`` (second field)."""
    with open(scen_path, encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            fields = line.rstrip("\n").split("\t")
            if number == 1 or not line.strip():
                continue
            if len(fields) < 2:
                raise ValueError(f"{scen_path}:{number}: expected tab-separated fields")
            return fields[1]
    raise ValueError(f"{scen_path}: no agent lines")


def movingai_sets(folder: str | os.PathLike[str], agent_counts: Sequence[int]) -> list[InstanceSet]:
    """Every ``.scen`` under ``folder`` (recursively) with the first N agents, one set per N.

    A scenario's map is the file its agent lines name, looked up beside the ``.scen``, in
    ``folder`` and in ``folder/maps``. Scenarios with fewer than N agents are skipped for that N.
    """
    root = Path(folder)
    if not root.is_dir():
        raise FileNotFoundError(f"movingai.folder {os.fspath(folder)!r} is not a directory")
    scens = sorted(root.rglob("*.scen"))
    if not scens:
        raise FileNotFoundError(f"movingai.folder {os.fspath(folder)!r} holds no .scen files")
    if not agent_counts:
        raise ValueError("movingai.agents must list at least one agent count")
    sets = []
    for count in agent_counts:
        instances, ids, sizes = [], [], []
        for scen in scens:
            map_name = Path(_scen_map_name(scen)).name
            candidates = [scen.parent / map_name, root / map_name, root / "maps" / map_name]
            map_path = next((p for p in candidates if p.is_file()), None)
            if map_path is None:
                raise FileNotFoundError(
                    f"{scen}: map {map_name!r} not found (looked in "
                    f"{', '.join(str(p.parent) for p in candidates)})"
                )
            try:
                inst = Instance.from_movingai(map_path, scen, int(count))
            except ValueError as error:
                if "fewer than" in str(error):
                    continue
                raise
            instances.append(inst)
            ids.append(str(scen.relative_to(root)))
            sizes.append(max(inst.shape))
        if not instances:
            raise ValueError(f"no scenario under {os.fspath(folder)!r} has {count} agents")
        size = max(sizes)
        sets.append(
            InstanceSet(
                suite="movingai",
                name=f"movingai_{int(count)}_agents",
                num_agents=int(count),
                size=size,
                density=float(np.mean([inst.obstacle_density for inst in instances])),
                max_steps=primal_step_cap(size),
                collision_system="priority",
                instances=instances,
                ids=ids,
            )
        )
    return sets


def random_sets(
    size: int, densities: Sequence[float], agent_counts: Sequence[int], count: int, seed: int
) -> list[InstanceSet]:
    """``count`` random instances per (agents, density), seeded by ``(seed, agents, density)``
    so that one set does not change when others are added."""
    sets = []
    for agents in agent_counts:
        for density in densities:
            sequence = np.random.SeedSequence([int(seed), int(agents), int(round(density * 1e6))])
            rng = np.random.default_rng(sequence)
            instances = [random_instance(int(size), float(density), int(agents), rng)
                         for _ in range(int(count))]
            sets.append(
                InstanceSet(
                    suite="random",
                    name=f"random_{int(agents)}_agents_{int(size)}_size_{density:g}_density",
                    num_agents=int(agents),
                    size=int(size),
                    density=float(density),
                    max_steps=primal_step_cap(int(size)),
                    collision_system="priority",
                    instances=instances,
                )
            )
    return sets


def build_suite(
    name: str,
    *,
    limit: int | None = None,
    max_steps: int | None = None,
    collision_system: str | None = None,
    options: dict[str, Any] | None = None,
) -> list[InstanceSet]:
    """The sets of suite ``name`` (one of `SUITES`) under its protocol, with overrides.

    ``options`` are the suite's own settings: ``movingai``: ``folder``, ``agents``; ``random``:
    ``size``, ``densities``, ``agents``, ``count``, ``seed``; ``pogema_random``: ``agents``
    (a subset of 8/16/24/32/48/64, None for all).
    """
    options = dict(options or {})
    if limit is not None and (isinstance(limit, bool) or int(limit) != limit or limit < 1):
        raise ValueError(f"limit must be a positive integer or null, got {limit!r}")
    if name == "table1":
        sets = pico_sets("table1", 20, (0.0, 0.1, 0.2, 0.3))
    elif name == "large":
        sets = pico_sets("large", 40, (0.3,)) + pico_sets("large", 80, (0.3,))
    elif name == "ablation":
        sets = pico_sets("ablation", 80, (0.1,))
    elif name == "movingai":
        if not options.get("folder"):
            raise ValueError("suite=movingai needs movingai.folder=<folder of .map/.scen files>")
        sets = movingai_sets(options["folder"], list(options.get("agents") or ()))
    elif name == "random":
        sets = random_sets(
            size=int(options.get("size", 20)),
            densities=list(options.get("densities", (0.0, 0.1, 0.2, 0.3))),
            agent_counts=list(options.get("agents", (8, 16, 32, 64))),
            count=int(options.get("count", 100)),
            seed=int(options.get("seed", 0)),
        )
    elif name == "pogema_random":
        sets = pogema_sets(options.get("agents"))
    else:
        raise ValueError(f"unknown suite {name!r}; choose one of {', '.join(SUITES)}")
    if max_steps is not None:
        if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer or null, got {max_steps!r}")
        sets = [replace(s, max_steps=int(max_steps)) for s in sets]
    if collision_system is not None:
        if collision_system not in COLLISION_SYSTEMS:
            raise ValueError(
                f"collision_system must be 'priority', 'soft' or null, got {collision_system!r}"
            )
        sets = [replace(s, collision_system=collision_system) for s in sets]
    return [s.head(limit) for s in sets]
