"""cramp: crowd-aware decentralised multi-agent path finding (CRAMP) on TorchRL.

The top-level names are imported lazily so that ``import cramp`` stays cheap (no torch import
until something that needs it is touched).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cramp.lazy import lazy_exports

__version__ = "0.1.0"

_LAZY = {
    "Instance": ("cramp.instances", "Instance"),
    "MapFormatError": ("cramp.instances", "MapFormatError"),
    "InstanceError": ("cramp.instances", "InstanceError"),
    "solve": ("cramp.planning", "solve"),
    "validate": ("cramp.experts.validation", "validate"),
    "Solution": ("cramp.experts.solution", "Solution"),
}

_SUBPACKAGES = {
    "contracts",
    "curriculum",
    "distances",
    "envs",
    "evaluation",
    "experts",
    "instances",
    "models",
    "objectives",
    "policy",
    "training",
}

__all__ = [
    "Instance",
    "InstanceError",
    "MapFormatError",
    "Solution",
    "__version__",
    "solve",
    "validate",
]

if TYPE_CHECKING:  # pragma: no cover
    from cramp.experts.solution import Solution
    from cramp.experts.validation import validate
    from cramp.instances import Instance, InstanceError, MapFormatError
    from cramp.planning import solve


__getattr__, __dir__ = lazy_exports("cramp", globals(), _LAZY, _SUBPACKAGES)
