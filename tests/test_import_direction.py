"""The import direction of docs/architecture.md ("Layers"), checked on the source with `ast`.

Every ``import`` / ``from ... import`` of a cramp module anywhere in ``src/cramp`` counts: at
module level, inside functions and under ``TYPE_CHECKING`` alike, and so does a string naming a
cramp module (``"cramp.x.y"`` or ``"cramp.x.y:attr"``, the lazy targets of registries and
``importlib.import_module``). A module may import its own package and the layers below it, never
one above; and the graph between packages has no cycle. `KNOWN_UPWARD` lists the exceptions that
remain, each with its reason, so that any new upward import fails this test.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import cramp

SRC = Path(cramp.__file__).parent

# Lowest first. A package (or top-level module) may import from its own entry and from the
# entries before it. The entry points (last) may import anything below and each other, without
# a cycle.
LAYERS: tuple[tuple[str, ...], ...] = (
    # config_tree imports nothing of cramp: the packages read their presets from conf/ with it;
    # lazy holds the packages' shared lazy-attribute hook.
    ("contracts", "config_tree", "lazy"),
    ("distances",),
    ("instances",),
    ("curriculum",),
    ("envs",),
    ("experts",),
    ("models",),
    ("objectives",),
    ("policy",),
    ("training",),
    ("evaluation",),
    # Entry points: commands and the public facade.
    ("cramp", "planning", "train", "evaluate", "render", "report", "sweep_report", "export",
     "bench", "pretrained"),
)
LAYER_OF = {unit: level for level, units in enumerate(LAYERS) for unit in units}
ENTRY = len(LAYERS) - 1

# (importing module, imported module) pairs that go upward on purpose. Each needs a reason; the
# test also fails when an entry here no longer occurs (so the list only shrinks).
KNOWN_UPWARD: dict[tuple[str, str], str] = {
    ("cramp.models.timing", "cramp.bench.model"): (
        "the old command name `python -m cramp.models.timing`, a forwarding shim: the timing "
        "needs the env and the loss, so it lives in cramp.bench.model"
    ),
}

_MODULE_STRING = re.compile(r"^cramp(\.[A-Za-z_]\w*)+(:[A-Za-z_]\w*)?$")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _exists(name: str) -> bool:
    return name in MODULES


def _unit(module: str) -> str:
    """The layer unit of a cramp module: its top-level package or module under cramp."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "cramp"


def imports_of(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """``(line, imported cramp module)`` for every import and module-naming string in
    ``source`` (the code of ``module``)."""
    found: list[tuple[int, str]] = []
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                # ``from cramp.x import y`` imports cramp.x.y when y is a module of it.
                sub = f"{target}.{alias.name}"
                if _exists(sub):
                    found.append((node.lineno, sub))
                elif target == "cramp" and alias.name == "__version__":
                    continue  # package metadata: the root package is every module's parent
                else:
                    found.append((node.lineno, target))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if _MODULE_STRING.match(node.value):
                name = node.value.partition(":")[0]
                if _exists(name):
                    found.append((node.lineno, name))
    found = [(line, name) for line, name in found if name == "cramp" or name.startswith("cramp.")]
    return sorted(set(found))


def _edges() -> list[tuple[str, int, str]]:
    edges = []
    for module, path in MODULES.items():
        source = path.read_text(encoding="utf-8")
        for line, target in imports_of(source, module, path.name == "__init__.py"):
            if target != module:
                edges.append((module, line, target))
    return edges


EDGES = _edges()


def _upward(edges) -> list[str]:
    bad = []
    for module, line, target in edges:
        src, dst = LAYER_OF[_unit(module)], LAYER_OF[_unit(target)]
        if dst > src and (module, target) not in KNOWN_UPWARD:
            bad.append(f"{module}:{line} imports {target} ({_unit(module)} is below "
                       f"{_unit(target)})")
    return bad


def _cycles(edges, node=_unit) -> list[list[str]]:
    """Strongly connected components (size > 1) of the graph between ``node(module)``s (the
    layer units by default, the modules themselves with ``node=str``)."""
    graph: dict[str, set[str]] = {}
    for module, _, target in edges:
        if (module, target) in KNOWN_UPWARD:
            continue
        a, b = node(module), node(target)
        if a != b:
            graph.setdefault(a, set()).add(b)
            graph.setdefault(b, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(vertex: str) -> None:
        index[vertex] = low[vertex] = len(index)
        stack.append(vertex)
        on_stack.add(vertex)
        for nxt in sorted(graph[vertex]):
            if nxt not in index:
                visit(nxt)
                low[vertex] = min(low[vertex], low[nxt])
            elif nxt in on_stack:
                low[vertex] = min(low[vertex], index[nxt])
        if low[vertex] == index[vertex]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == vertex:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for vertex in sorted(graph):
        if vertex not in index:
            visit(vertex)
    return out


def test_every_unit_has_a_layer() -> None:
    units = {_unit(m) for m in MODULES}
    assert units <= set(LAYER_OF), sorted(units - set(LAYER_OF))


def test_no_import_goes_up_a_layer() -> None:
    assert EDGES, "no cramp imports found: the scan is broken"
    bad = _upward(EDGES)
    assert not bad, "\n".join(bad)


def test_no_cycle_between_packages() -> None:
    cycles = _cycles(EDGES)
    assert not cycles, cycles


def test_no_cycle_between_modules() -> None:
    """Inside a package too (function-level imports included): e.g. the remote collectors take
    `CollectorWorkerError` from `cramp.training.workers`, not from the collectors that build
    them."""
    cycles = _cycles(EDGES, node=str)
    assert not cycles, cycles


def test_known_exceptions_still_exist() -> None:
    seen = {(module, target) for module, _, target in EDGES}
    stale = [pair for pair in KNOWN_UPWARD if pair not in seen]
    assert not stale, f"remove from KNOWN_UPWARD: {stale}"


def test_contracts_import_nothing_from_cramp() -> None:
    assert not [e for e in EDGES if e[0] == "cramp.contracts"]


@pytest.mark.parametrize(
    "source, expected",
    [
        ("import cramp.training.loop\n", [(1, "cramp.training.loop")]),
        ("def f():\n    from cramp.training import loop\n", [(2, "cramp.training.loop")]),
        ("from cramp.training.config import TrainConfig\n", [(1, "cramp.training.config")]),
        ("TARGET = 'cramp.training.loop:run'\n", [(1, "cramp.training.loop")]),
        ("from cramp import __version__\n", []),
        ("from cramp import solve\n", [(1, "cramp")]),
        ("from . import registry\n", [(1, "cramp.experts.registry")]),
    ],
)
def test_the_scan_sees_every_kind_of_import(source: str, expected) -> None:
    assert imports_of(source, "cramp.experts.demonstrations") == expected


def test_the_checks_see_a_violation_and_a_cycle() -> None:
    upward = [("cramp.experts.demonstrations", 1, "cramp.planning")]
    assert _upward(upward)
    cycle = [("cramp.models.policy", 1, "cramp.objectives.loss"),
             ("cramp.objectives.loss", 1, "cramp.models.keys")]
    assert _cycles(cycle) == [["models", "objectives"]]
    assert _cycles(cycle, node=str) == []
