"""Centralised experts (paper III-C): ODrM*, LaCAM/PIBT, the `Solution` type and `validate`.

Names are imported lazily so that importing one planner does not compile the others' numba
kernels. ``demonstration`` (expert joint actions for imitation) lives in
`cramp.experts.demonstrations`; the planner registry and ``solve`` (``cramp.solve``) in
`cramp.experts.registry`.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "Solution": ("cramp.experts.solution", "Solution"),
    "path_metrics": ("cramp.experts.solution", "path_metrics"),
    "arrival_times": ("cramp.experts.solution", "arrival_times"),
    "validate": ("cramp.experts.validation", "validate"),
    "ValidationReport": ("cramp.experts.validation", "ValidationReport"),
    "PlanValidationError": ("cramp.experts.validation", "PlanValidationError"),
    "demonstration": ("cramp.experts.demonstrations", "demonstration"),
    "Demonstration": ("cramp.experts.demonstrations", "Demonstration"),
    "DemonstrationError": ("cramp.experts.demonstrations", "DemonstrationError"),
    "plan_to_actions": ("cramp.experts.demonstrations", "plan_to_actions"),
    "warmup": ("cramp.experts.lacam", "warmup"),
}
_SUBMODULES = {
    "bruteforce",
    "demonstrations",
    "lacam",
    "odrmstar",
    "pibt",
    "pibt_planner",
    "registry",
    "shield",
    "solution",
    "validation",
}

__all__ = [*_LAZY, *sorted(_SUBMODULES)]


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        value = importlib.import_module(f"cramp.experts.{name}")
    elif name in _LAZY:
        module_name, attr = _LAZY[name]
        value = getattr(importlib.import_module(module_name), attr)
    else:
        raise AttributeError(f"module 'cramp.experts' has no attribute {name!r}")
    globals()[name] = value
    return value
