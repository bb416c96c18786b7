"""``cramp.solve``: one entry point for every planner, dispatched through a registry.

The registry and `solve` live in :mod:`cramp.experts.registry`, below everything that uses them;
this module is the public face (``cramp.solve``, ``cramp.planning.register_planner``, ...) and
the one place that makes the learned policy known to it without importing torch: it declares
``"policy"`` as provided by :mod:`cramp.policy.planner`, which registers itself (its options,
its validator) when the first ``solve(planner="policy")`` imports it.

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

from cramp.experts import registry as _registry
from cramp.experts.registry import (  # noqa: F401 (_REGISTRY, _jsonable, _resolve: old names)
    _REGISTRY,
    KINDS,
    OptionCheck,
    PlannerFn,
    PlannerSpec,
    _jsonable,
    _resolve,
    available_planners,
    declare_planner,
    planner_spec,
    planners,
    register_planner,
    solve,
)

# The public face re-exports exactly the registry's public names.
__all__ = list(_registry.__all__)

# The learned policy runs in the env; its module imports torch, so it is only declared here and
# registers itself on first use (its executed paths may fail to reach the goals but never
# conflict, hence not "collision free").
declare_planner("policy", "cramp.policy.planner")
