"""Evaluation under the paper's protocol: suites, metrics, tables, plots and animations
(Paper IV). See docs/evaluation.md.

Names are imported lazily so that ``cramp.evaluation.metrics`` (numpy only) does not pull in
torch or matplotlib.
"""

from __future__ import annotations

from cramp.lazy import lazy_exports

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


# Each name lives under its own name in its module.
__getattr__, __dir__ = lazy_exports(
    "cramp.evaluation", globals(), {name: (module, name) for name, module in _LAZY.items()}
)
