"""The planner registry and `solve`: one entry point for every planner, below all its users.

Planners register a callable ``fn(instance, *, time_limit, **options) -> (paths | None, info)``
under a name with `register_planner`, with the options it accepts, their defaults, a validator
for their values and a ``kind``; `solve` checks the common arguments and the planner's options
before anything runs, times the call, validates the returned paths with the independent checker
(`cramp.validate`) and wraps everything in a `Solution`. A time-out is a normal result
(``success=False``, usually ``paths=None``), never an exception.

Each package registers its own planners: this module registers the experts' (``"odrmstar"``,
``"lacam"``, ``"pibt"``; below, with lazy ``"module:function"`` targets so that registering
compiles no numba kernel), and :mod:`cramp.policy.planner` registers ``"policy"`` when it is
imported. A package that must not be imported up front (``cramp.policy`` imports torch) is made
known with `declare_planner` by a layer above it (``cramp.planning`` declares ``"policy"``): the
registry imports the named module the first time the planner is asked for, and that module
registers itself. Everything else that names planners (``cramp.solve``, the training config's
expert planners, the evaluation's planner kinds, the benchmarks' choices) reads this registry.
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

__all__ = [
    "KINDS",
    "OptionCheck",
    "PlannerFn",
    "PlannerSpec",
    "available_planners",
    "declare_planner",
    "planner_spec",
    "planners",
    "register_planner",
    "solve",
]

PlannerFn = Callable[..., tuple[Any, dict]]
OptionCheck = Callable[[dict[str, Any]], None]
"""Raises ``ValueError`` naming the argument when an option value is unusable."""

KINDS = ("centralised", "stepwise", "learned", "other")
"""``centralised``: plans the whole episode for all agents at once (an expert to imitate, a
reference in the tables); ``stepwise``: acts step by step under the protocol with no learning
(PIBT); ``learned``: a trained policy; ``other``: anything else (the default)."""


@dataclass(frozen=True)
class PlannerSpec:
    """A registered planner.

    ``target`` is the callable or a lazy ``"module:function"`` reference (so that registering
    does not import numba kernels); ``options`` are the keyword arguments it accepts besides
    ``time_limit``; ``defaults`` fill options the caller leaves out; ``check`` (a callable or a
    lazy ``"module:function"``) validates the merged options before the planner runs;
    ``collision_free`` says the planner promises conflict-free paths (a conflict is then a bug
    and raises ``RuntimeError``); ``kind`` is one of `KINDS`.
    """

    name: str
    target: PlannerFn | str
    options: frozenset[str]
    defaults: tuple[tuple[str, Any], ...] = ()
    collision_free: bool = True
    check: OptionCheck | str | None = None
    kind: str = "other"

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
_PROVIDERS: dict[str, str] = {}
"""Declared but not yet registered planners: name -> the module that registers it on import."""


def register_planner(
    name: str,
    target: PlannerFn | str,
    *,
    options: Iterable[str] = (),
    defaults: dict[str, Any] | None = None,
    collision_free: bool = True,
    check: OptionCheck | str | None = None,
    kind: str = "other",
    replace: bool = False,
) -> None:
    """Make ``planner=name`` available to `solve` (``replace=True`` to override a name);
    ``check(options)`` raises ``ValueError`` for unusable option values; ``kind`` is one of
    `KINDS`. A name only declared (`declare_planner`) is registered here for good."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"planner name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"planner {name!r} is already registered (pass replace=True)")
    if kind not in KINDS:
        raise ValueError(f"planner kind must be one of {KINDS}, got {kind!r}")
    _REGISTRY[name] = PlannerSpec(
        name=name,
        target=target,
        options=frozenset(options),
        defaults=tuple(sorted((defaults or {}).items())),
        collision_free=collision_free,
        check=check,
        kind=kind,
    )
    _PROVIDERS.pop(name, None)


def declare_planner(name: str, module: str) -> None:
    """Make ``planner=name`` known without importing ``module`` yet: the first `solve` (or
    `planner_spec`) for it imports ``module``, which must `register_planner` the name."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"planner name must be a non-empty string, got {name!r}")
    if name not in _REGISTRY:
        _PROVIDERS[name] = module


def available_planners() -> list[str]:
    """Names accepted by ``solve(planner=...)``."""
    return sorted({*_REGISTRY, *_PROVIDERS})


def planners(kind: str) -> tuple[str, ...]:
    """The registered planners of one `KINDS` entry, in registration order (declared planners
    count once their module registered them)."""
    if kind not in KINDS:
        raise ValueError(f"planner kind must be one of {KINDS}, got {kind!r}")
    return tuple(name for name, spec in _REGISTRY.items() if spec.kind == kind)


def planner_spec(name: str) -> PlannerSpec:
    """The `PlannerSpec` registered as ``name`` (importing its declared module if needed);
    ``ValueError`` naming the argument ``planner`` for an unknown name."""
    if isinstance(name, str) and name not in _REGISTRY and name in _PROVIDERS:
        importlib.import_module(_PROVIDERS[name])
        if name not in _REGISTRY:
            raise RuntimeError(
                f"module {_PROVIDERS[name]!r} was declared to register planner {name!r} but "
                "did not"
            )
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(
            f"argument 'planner': unknown planner {name!r}; known: {available_planners()}"
        )
    return _REGISTRY[name]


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
    ``seed``, ``guidance``, see :func:`cramp.policy.solve_with_policy`). ``success`` is True only
    when the paths reach every goal and pass `cramp.validate`; on a time-out ``success`` is
    False, ``paths`` is None and ``info["status"]`` / ``info["reason"]`` say why. Bad arguments
    raise ``ValueError`` naming the argument.
    """
    spec = planner_spec(planner)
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


# --- The experts' planners -------------------------------------------------------------------
# Registered here, in their own package, with lazy targets: `import cramp.experts.registry`
# imports none of the planner modules. Each validator lives beside its planner.

# ODrM* (paper III-C), the expert CRAMP imitates.
register_planner(
    "odrmstar",
    "cramp.experts.odrmstar:plan",
    options=("inflation",),
    defaults={"inflation": 2.0},
    check="cramp.experts.odrmstar:check_options",
    kind="centralised",
)
# LaCAM, the centralised reference (and the second expert).
register_planner(
    "lacam",
    "cramp.experts.lacam:plan",
    options=("seed",),
    defaults={"seed": 0},
    check="cramp.experts.lacam:check_options",
    kind="centralised",
)
# PIBT with no learning, executed step by step under the protocol (the baseline a learned
# policy must beat): its executed paths never conflict (a conflict is a bug), but may stop
# short of the goals at max_steps.
register_planner(
    "pibt",
    "cramp.experts.pibt_planner:plan",
    options=("collision_system", "max_steps", "seed", "swap"),
    defaults={"collision_system": "priority", "max_steps": 256, "seed": 0, "swap": False},
    check="cramp.experts.pibt_planner:check_options",
    kind="stepwise",
)
# The same with PIBT's swap technique (Okumura, IJCAI 2023): its own name, so that evaluation
# tables show it as a row of its own beside plain PIBT.
register_planner(
    "pibt_swap",
    "cramp.experts.pibt_planner:plan",
    options=("collision_system", "max_steps", "seed"),
    defaults={"collision_system": "priority", "max_steps": 256, "seed": 0, "swap": True},
    check="cramp.experts.pibt_planner:check_options",
    kind="stepwise",
)
