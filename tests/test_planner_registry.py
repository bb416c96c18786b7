"""The planner registry (`cramp.experts.registry`): kinds, lazy declarations, and the name lists
that derive from it."""

from __future__ import annotations

import subprocess
import sys
import types

import numpy as np
import pytest

from cramp import planning
from cramp.experts import registry
from cramp.instances import Instance


def _instance():
    grid = np.array([[c == "#" for c in row] for row in ["#####", ".....", "##.##"]])
    return Instance(grid, [[1, 0], [1, 4]], [[1, 4], [1, 0]])


def test_planning_is_the_registry() -> None:
    assert planning.solve is registry.solve
    assert planning.register_planner is registry.register_planner
    assert planning._REGISTRY is registry._REGISTRY
    import cramp

    assert cramp.solve is registry.solve


def test_kinds_of_the_built_in_planners() -> None:
    assert registry.planners("centralised") == ("odrmstar", "lacam")
    assert registry.planners("stepwise") == ("pibt", "pibt_swap")
    assert set(planning.available_planners()) >= {"odrmstar", "lacam", "pibt", "policy"}
    with pytest.raises(ValueError, match="kind"):
        registry.planners("bogus")


def test_the_name_lists_derive_from_the_registry() -> None:
    from cramp.evaluation import config as eval_config
    from cramp.evaluation import tables
    from cramp.training.config import EXPERT_PLANNERS

    assert EXPERT_PLANNERS == registry.planners("centralised")
    assert set(eval_config.CENTRALISED_PLANNERS) == set(registry.planners("centralised"))
    assert eval_config.STEPWISE_PLANNERS == registry.planners("stepwise")
    assert tables.REFERENCE_PLANNERS == eval_config.CENTRALISED_PLANNERS
    assert tables.NO_LEARNING_PLANNERS == eval_config.STEPWISE_PLANNERS


def test_each_expert_validates_its_own_options() -> None:
    for planner, options, name in [
        ("odrmstar", {"inflation": 0.5}, "inflation"),
        ("lacam", {"seed": 1.5}, "seed"),
        ("pibt", {"max_steps": 0}, "max_steps"),
        ("pibt", {"collision_system": "hard"}, "collision_system"),
        ("pibt", {"seed": "x"}, "seed"),
    ]:
        with pytest.raises(ValueError, match=name):
            planning.solve(_instance(), planner=planner, **options)


def test_a_declared_planner_is_imported_on_first_use(monkeypatch) -> None:
    module = types.ModuleType("cramp_test_lazy_planner")
    module.imported = 0

    def load():  # what `import cramp_test_lazy_planner` does: register itself
        module.imported += 1
        registry.register_planner(
            "test-lazy", lambda inst, *, time_limit: (np.asarray(inst.starts)[None], {}),
            collision_free=False, kind="other",
        )
        return module

    monkeypatch.setattr(registry.importlib, "import_module",
                        lambda name: load() if name == "cramp_test_lazy_planner" else None)
    registry.declare_planner("test-lazy", "cramp_test_lazy_planner")
    try:
        assert "test-lazy" in planning.available_planners()
        assert module.imported == 0
        solution = planning.solve(_instance(), planner="test-lazy", time_limit=1.0)
        assert module.imported == 1 and not solution.success
        planning.solve(_instance(), planner="test-lazy", time_limit=1.0)
        assert module.imported == 1
    finally:
        registry._REGISTRY.pop("test-lazy", None)
        registry._PROVIDERS.pop("test-lazy", None)


def test_a_declaration_that_registers_nothing_is_an_error(monkeypatch) -> None:
    monkeypatch.setattr(registry.importlib, "import_module", lambda name: None)
    registry.declare_planner("test-empty", "nowhere")
    try:
        with pytest.raises(RuntimeError, match="did not"):
            planning.solve(_instance(), planner="test-empty")
    finally:
        registry._PROVIDERS.pop("test-empty", None)


def test_importing_planning_imports_neither_torch_nor_numba() -> None:
    code = ("import sys, cramp.planning as p; p.available_planners(); "
            "print('torch' in sys.modules, 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=300)
    assert out.stdout.split() == ["False", "False"]
