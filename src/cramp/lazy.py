"""Lazy package attributes (PEP 562): a package names what it exports and where each name
lives, and the module holding it is imported on first access, so ``import cramp`` and
``import cramp.envs`` stay cheap (no torch or numba until something needs them).

Imports nothing of cramp, so every package may use it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str,
    namespace: dict[str, Any],
    attributes: Mapping[str, tuple[str, str]],
    submodules: Iterable[str] = (),
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` (whose ``globals()`` is
    ``namespace``): ``attributes`` maps an exported name to ``(module, attribute)``;
    ``submodules`` are names of ``package.<name>`` that resolve to the submodule itself. A
    resolved name is stored in ``namespace``, so each is looked up once."""
    attributes = dict(attributes)
    submodules = frozenset(submodules)

    def __getattr__(name: str) -> Any:
        if name in attributes:
            module_name, attr = attributes[name]
            value = getattr(importlib.import_module(module_name), attr)
        elif name in submodules:
            value = importlib.import_module(f"{package}.{name}")
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(attributes) | submodules)

    return __getattr__, __dir__
