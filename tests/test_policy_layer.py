"""The inference layer stays below training: nothing in `cramp.policy` imports `cramp.training`
(or anything above it), at module level or inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import cramp

POLICY = Path(cramp.__file__).parent / "policy"
# Layers above inference: training, evaluation and the entry points.
ABOVE = ("cramp.training", "cramp.evaluation", "cramp.train", "cramp.evaluate",
         "cramp.render", "cramp.report", "cramp.bench", "cramp.export", "cramp.sweep_report")


def _imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def test_policy_package_imports_nothing_above_it() -> None:
    files = sorted(POLICY.glob("*.py"))
    assert files, POLICY
    bad = [
        f"{path.name}:{line} imports {name}"
        for path in files
        for line, name in _imports(path)
        if any(name == top or name.startswith(top + ".") for top in ABOVE)
    ]
    assert not bad, bad


def test_the_check_sees_a_violation(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text("def f():\n    from cramp.training import loop\n", encoding="utf-8")
    assert _imports(sample) == [(2, "cramp.training")]
