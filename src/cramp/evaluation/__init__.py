"""Evaluation under the paper's protocol: suites, metrics, tables, plots and animations
(Paper IV; issue 5). See docs/evaluation.md.

Names are imported lazily so that ``cramp.evaluation.metrics`` (numpy only) does not pull in
torch or matplotlib.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "EpisodeRecord": "cramp.evaluation.metrics",
    "aggregate": "cramp.evaluation.metrics",
    "episode_metrics": "cramp.evaluation.metrics",
    "InstanceSet": "cramp.evaluation.protocol",
    "SUITES": "cramp.evaluation.protocol",
    "build_suite": "cramp.evaluation.protocol",
    "PolicyProvider": "cramp.evaluation.policies",
    "baseline_provider": "cramp.evaluation.policies",
    "run_policy": "cramp.evaluation.policies",
    "run_policy_on_set": "cramp.evaluation.policies",
    "run_planner_on_set": "cramp.evaluation.planners",
    "load_checkpoint_provider": "cramp.evaluation.checkpoint_policy",
    "EvaluationConfig": "cramp.evaluation.config",
    "evaluate": "cramp.evaluation.runner",
    "write_outputs": "cramp.evaluation.runner",
    "Episode": "cramp.evaluation.rendering",
    "render_gif": "cramp.evaluation.rendering",
    "render_svg": "cramp.evaluation.rendering",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'cramp.evaluation' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
