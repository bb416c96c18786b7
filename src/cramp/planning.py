"""``cramp.solve``: one entry point for every planner, dispatched through a registry.

Planners register a callable ``fn(instance, *, time_limit, **options) -> (paths | None, info)``
under a name with `register_planner`, with the options it accepts and a validator for their
values; `solve` checks the common arguments and the planner's options before anything runs,
times the call, validates the returned paths with the independent checker (`cramp.validate`)
and wraps everything in a `Solution`. A time-out is a normal result (``success=False``, usually
``paths=None``), never an exception. Built in: ``"odrmstar"`` (paper III-C, the expert),
``"lacam"`` (LaCAM, the centralised reference), ``"pibt"`` (PIBT step by step on BFS
preferences, no learning) and ``"policy"`` (a trained CRAMP policy, :mod:`cramp.policy`).
"""

from __future__ import annotations

import importlib
import numbers
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cramp.experts.solution import Solution
from cramp.experts.validation import validate

PlannerFn = Callable[..., tuple[Any, dict]]
OptionCheck = Callable[[dict[str, Any]], None]
"""Raises ``ValueError`` naming the argument when an option value is unusable."""


@dataclass(frozen=True)
class PlannerSpec:
    """A registered planner.

    ``target`` is the callable or a lazy ``"module:function"`` reference (so that registering
    does not import numba kernels); ``options`` are the keyword arguments it accepts besides
    ``time_limit``; ``defaults`` fill options the caller leaves out; ``check`` (a callable or a
    lazy ``"module:function"``) validates the merged options before the planner runs;
    ``collision_free`` says the planner promises conflict-free paths (a conflict is then a bug
    and raises ``RuntimeError``).
    """

    name: str
    target: PlannerFn | str
    options: frozenset[str]
    defaults: tuple[tuple[str, Any], ...] = ()
    collision_free: bool = True
    check: OptionCheck | str | None = None

    def resolve(self) -> PlannerFn:
        return _resolve(self.target)

    def check_options(self, options: dict[str, Any]) -> None:
        if self.check is not None:
            _resolve(self.check)(options)


def _resolve(target: Callable[..., Any] | str) -> Callable[..., Any]:
    if callable(target):
        return target
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


_REGISTRY: dict[str, PlannerSpec] = {}


def register_planner(
    name: str,
    target: PlannerFn | str,
    *,
    options: Iterable[str] = (),
    defaults: dict[str, Any] | None = None,
    collision_free: bool = True,
    check: OptionCheck | str | None = None,
    replace: bool = False,
) -> None:
    """Make ``planner=name`` available to `solve` (``replace=True`` to override a name);
    ``check(options)`` raises ``ValueError`` for unusable option values."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"planner name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"planner {name!r} is already registered (pass replace=True)")
    _REGISTRY[name] = PlannerSpec(
        name=name,
        target=target,
        options=frozenset(options),
        defaults=tuple(sorted((defaults or {}).items())),
        collision_free=collision_free,
        check=check,
    )


def available_planners() -> list[str]:
    """Names accepted by ``solve(planner=...)``."""
    return sorted(_REGISTRY)


def _check_inflation(options: dict[str, Any]) -> None:
    inflation = options["inflation"]
    if (
        isinstance(inflation, bool)
        or not isinstance(inflation, numbers.Real)
        or not np.isfinite(inflation)
        or inflation < 1
    ):
        raise ValueError(f"argument 'inflation' must be a number >= 1, got {inflation!r}")


register_planner(
    "odrmstar",
    "cramp.experts.odrmstar:plan",
    options=("inflation",),
    defaults={"inflation": 2.0},
    check=_check_inflation,
)
register_planner("lacam", "cramp.experts.lacam:plan", options=("seed",), defaults={"seed": 0})
# PIBT with no learning, executed step by step under the protocol (the baseline a learned
# policy must beat): its executed paths never conflict (a conflict is a bug), but may stop
# short of the goals at max_steps. Its plan function checks its own arguments first.
register_planner(
    "pibt",
    "cramp.experts.pibt_planner:plan",
    options=("collision_system", "max_steps", "seed"),
    defaults={"collision_system": "priority", "max_steps": 256, "seed": 0},
)
# The learned policy runs in the env. Registered lazily, so `import cramp.planning` does not
# import torch; its executed paths may fail to reach the goals but never conflict (the env's
# collision system forbids it), hence not "collision free".
register_planner(
    "policy",
    "cramp.policy.planner:plan",
    options=(
        "checkpoint", "collision_system", "max_steps",
        "decode", "temperature", "mask", "shield", "seed",
    ),
    collision_free=False,
    check="cramp.policy.planner:check_planner_options",
)


def _check_instance(instance: Any) -> tuple[np.ndarray, np.ndarray]:
    missing = [name for name in ("grid", "starts", "goals") if not hasattr(instance, name)]
    if missing:
        raise ValueError(
            f"argument 'instance' must be a cramp.Instance (missing {', '.join(missing)}), "
            f"got {type(instance).__name__}"
        )
    return np.asarray(instance.starts), np.asarray(instance.goals)


def solve(
    instance: Any,
    planner: str = "odrmstar",
    *,
    time_limit: float = 5.0,
    **options: Any,
) -> Solution:
    """Plan paths for ``instance`` with the named planner and return a `Solution`.

    ``time_limit`` (seconds, > 0) bounds the search; options go to the planner (``odrmstar``:
    ``inflation`` >= 1, default 2.0; ``lacam``: ``seed``, default 0; ``pibt``:
    ``collision_system``, ``max_steps``, ``seed``; ``policy``: ``checkpoint``,
    ``collision_system``, ``max_steps``, ``decode``, ``temperature``, ``mask``, ``shield``,
    ``seed``, see :func:`cramp.policy.solve_with_policy`). ``success`` is True only
    when the paths reach every goal and pass `cramp.validate`; on a time-out ``success`` is
    False, ``paths`` is None and ``info["status"]`` / ``info["reason"]`` say why. Bad arguments
    raise ``ValueError`` naming the argument.
    """
    if not isinstance(planner, str) or planner not in _REGISTRY:
        raise ValueError(
            f"argument 'planner': unknown planner {planner!r}; known: {available_planners()}"
        )
    spec = _REGISTRY[planner]
    if (
        isinstance(time_limit, bool)
        or not isinstance(time_limit, numbers.Real)
        or not np.isfinite(time_limit)
        or time_limit <= 0
    ):
        raise ValueError(
            f"argument 'time_limit' must be a positive number of seconds, got {time_limit!r}"
        )
    unknown = sorted(set(options) - spec.options)
    if unknown:
        raise ValueError(
            f"argument(s) {unknown} not accepted by planner {planner!r} "
            f"(it accepts {sorted(spec.options) or 'none'})"
        )
    starts, goals = _check_instance(instance)
    call_options = {**dict(spec.defaults), **options}
    spec.check_options(call_options)

    function = spec.resolve()
    began = time.perf_counter()
    paths, info = function(instance, time_limit=float(time_limit), **call_options)
    runtime = time.perf_counter() - began
    info = dict(info or {})

    success = False
    if paths is not None:
        paths = np.asarray(paths, dtype=np.int64)
        report = validate(instance, paths, require_goals=False)
        if not report.ok and spec.collision_free:
            raise RuntimeError(f"planner {planner!r} returned an invalid plan: {report}")
        success = report.ok and bool(np.array_equal(paths[-1], goals))
        if not report.ok:
            info["violations"] = report.messages
    return Solution.from_paths(
        planner, paths, goals, success=success, runtime_s=runtime, info=_jsonable(info)
    )


def _jsonable(info: dict[str, Any]) -> dict[str, Any]:
    """Planner counters as plain Python values, so `Solution.to_json` always works."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if isinstance(value, np.generic):
            value = value.item()
        elif isinstance(value, np.ndarray):
            value = value.tolist()
        elif not isinstance(value, (str, int, float, bool, list, dict, type(None))):
            value = repr(value)
        out[str(key)] = value
    return out
