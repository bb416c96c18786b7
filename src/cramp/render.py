"""``python -m cramp.render [key=value ...]``: animate one episode (GIF + SVG, paper Fig. 1
style), or two planners side by side on the same instance.

Keys (Hydra-style ``key=value`` overrides; lists as ``[a,b]``):

* the instance, one of: ``set=<PICO set name or .npz> index=<k>`` (default
  ``set=8_agents_20_size_0.1_density index=0``), or ``map=<.map> scen=<.scen> agents=<N>``;
* ``planner=lacam`` or ``planner=[lacam,greedy]`` (up to four panels): ``lacam``,
  ``odrmstar``, ``pibt`` (no learning), ``policy`` (``checkpoint=``, default the shipped
  policy; how it acts: ``decode=greedy|sample``, ``temperature=1.0``,
  ``mask=valid|walls|none``, ``shield=none|pibt|pibt_swap``, ``guidance=0``, seeded by ``seed``), or
  the baselines ``stay``, ``random``, ``greedy``;
* ``max_steps`` (default: the PRIMAL cap for the map size), ``collision_system=priority``,
  ``time_limit=10``, ``cell=24`` (pixels per cell), ``out=render`` (writes ``<out>.gif`` and
  ``<out>.svg``), ``format=both|gif|svg``, ``seed=0``, ``device=cpu``.

Exit status: 0 written; 2 invalid arguments.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from cramp.evaluation.config import EvaluationConfig

EXIT_USAGE = 2

_DEFAULTS: dict[str, Any] = {
    "set": "8_agents_20_size_0.1_density",
    "index": 0,
    "map": None,
    "scen": None,
    "agents": None,
    "planner": ["lacam"],
    "checkpoint": None,
    "max_steps": None,
    "collision_system": "priority",
    "time_limit": 10.0,
    "cell": 24,
    "out": "render",
    "format": "both",
    "seed": 0,
    "device": "cpu",
    "decode": "sample",
    "temperature": 1.0,
    "mask": "valid",
    "shield": "none",
    "guidance": 0.0,
}
_EXECUTION_KEYS = ("decode", "temperature", "mask", "shield", "seed", "guidance")


def _value(text: str) -> Any:
    if text.startswith("[") and text.endswith("]"):
        return [_value(item.strip()) for item in text[1:-1].split(",") if item.strip()]
    if text in ("null", "None"):
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_overrides(argv: Sequence[str]) -> dict[str, Any]:
    """``key=value`` arguments on top of the defaults; raises ``ValueError`` naming every bad
    one at once (one problem per line), as the training and evaluation apps do."""
    options = dict(_DEFAULTS)
    problems = []
    for arg in argv:
        key, sep, text = arg.partition("=")
        if not sep or not key:
            problems.append(f"argument {arg!r}: expected key=value")
        elif key not in _DEFAULTS:
            problems.append(f"argument {arg!r}: unknown key {key!r}; known: {sorted(_DEFAULTS)}")
        else:
            options[key] = _value(text)
    if isinstance(options["planner"], str):
        options["planner"] = [options["planner"]]
    if options["format"] not in ("both", "gif", "svg"):
        problems.append(f"format must be both, gif or svg, got {options['format']!r}")
    # The planner names and execution keys are checked as the evaluation app checks them
    # (before torch loads).
    check = EvaluationConfig(planners=list(options["planner"]),
                             **{key: options[key] for key in _EXECUTION_KEYS})
    problems.extend(check.planner_problems())
    problems.extend(check.execution_problems())
    if problems:
        raise ValueError("\n  - ".join(["invalid render arguments:", *problems]))
    return options


def _instance(options: dict[str, Any]) -> Any:
    from cramp.instances import Instance, load_pico_set

    if options["map"] is not None or options["scen"] is not None:
        if options["map"] is None or options["scen"] is None:
            raise ValueError("map= and scen= go together")
        return Instance.from_movingai(options["map"], options["scen"], options["agents"])
    instances = load_pico_set(str(options["set"]))
    index = options["index"]
    if not isinstance(index, int) or not 0 <= index < len(instances):
        raise ValueError(f"index must be in 0..{len(instances) - 1}, got {index!r}")
    return instances[index]


def render(options: dict[str, Any]) -> list[str]:
    """Run the planners on the instance and write the animations; return the written paths."""
    from cramp.evaluation.planners import SEARCH_PLANNERS, run_planner_on_set
    from cramp.evaluation.policies import baseline_provider, run_policy_on_set
    from cramp.evaluation.protocol import InstanceSet, primal_step_cap
    from cramp.evaluation.rendering import Episode, render_gif, render_svg

    instance = _instance(options)
    cap = options["max_steps"] or primal_step_cap(max(instance.shape))
    instance_set = InstanceSet(
        suite="render", name="render", num_agents=instance.num_agents,
        size=max(instance.shape), density=instance.obstacle_density, max_steps=int(cap),
        collision_system=str(options["collision_system"]), instances=[instance],
    )
    episodes = []
    for planner in options["planner"]:
        if planner in SEARCH_PLANNERS:
            record = run_planner_on_set(planner, instance_set,
                                        time_limit=float(options["time_limit"]),
                                        seed=int(options["seed"]))[0]
        else:
            if planner == "policy":
                from cramp.evaluation.checkpoint_policy import load_checkpoint_provider

                # No checkpoint: the policy that ships with the package (cramp.pretrained).
                from cramp.policy import Execution

                execution = Execution(**{key: options[key] for key in _EXECUTION_KEYS})
                provider = load_checkpoint_provider(options["checkpoint"] or None,
                                                    options["device"], execution=execution)
            else:
                provider = baseline_provider(str(planner), seed=int(options["seed"]))
            record = run_policy_on_set(provider, instance_set, device=options["device"])[0]
        outcome = f"{record.makespan} steps" if record.success else f"failed ({cap} steps)"
        assert record.paths is not None  # a run keeps its episodes' paths
        episodes.append(Episode(record.paths, f"{planner}: {outcome}"))
    written = []
    stem = str(options["out"])
    if options["format"] in ("both", "gif"):
        render_gif(f"{stem}.gif", instance.grid, instance.goals, episodes,
                   cell=int(options["cell"]))
        written.append(f"{stem}.gif")
    if options["format"] in ("both", "svg"):
        render_svg(f"{stem}.svg", instance.grid, instance.goals, episodes,
                   cell=int(options["cell"]))
        written.append(f"{stem}.svg")
    return written


def main(argv: Sequence[str] | None = None) -> int:
    try:
        options = parse_overrides(sys.argv[1:] if argv is None else argv)
        written = render(options)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_USAGE
    print("wrote " + ", ".join(written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
