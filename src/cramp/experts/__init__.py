"""Centralised experts (paper III-C): ODrM*, LaCAM/PIBT, the `Solution` type and `validate`.

Names are imported lazily so that importing one planner does not compile the others' numba
kernels. ``demonstration`` (expert joint actions for imitation) lives in
`cramp.experts.demonstrations`; the planner registry and ``solve`` (``cramp.solve``) in
`cramp.experts.registry`.
"""

from __future__ import annotations

from cramp.lazy import lazy_exports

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


__getattr__, __dir__ = lazy_exports("cramp.experts", globals(), _LAZY, _SUBMODULES)
