"""``python -m cramp.evaluate [key=value ...]``: evaluate planners on a benchmark suite under
the paper's protocol (Paper IV) and write records, tables, plots and animations.

Hydra composes ``conf/evaluate/evaluate.yaml`` (packaged as ``cramp/conf`` in wheels); every
key is a command-line override, e.g. ``python -m cramp.evaluate suite=table1 planner=lacam limit=5``
or ``planner=[policy,lacam] checkpoint=outputs/run/checkpoints/latest.pt render=2``. Outputs
go to ``out`` (default ``eval/<suite>/<date_time>``). See docs/evaluation.md.

Exit status: 0 done; 2 invalid configuration (every problem listed).
"""

from __future__ import annotations

import sys
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from cramp.config_tree import config_dir

EXIT_CONFIG = 2


def build_config(raw: dict[str, Any]) -> Any:
    """An `EvaluationConfig` from the composed config (a plain dict)."""
    from cramp.evaluation.config import EvaluationConfig

    planners = raw.get("planner")
    planners = [planners] if isinstance(planners, str) else list(planners or [])
    suite = raw.get("suite")
    options = raw.get(suite) if isinstance(raw.get(suite), dict) else {}
    return EvaluationConfig(
        suite=suite,
        planners=[str(p) for p in planners],
        checkpoint=raw.get("checkpoint"),
        limit=raw.get("limit"),
        workers=raw.get("workers", 1),
        time_limit=raw.get("time_limit", 10.0),
        max_steps=raw.get("max_steps"),
        collision_system=raw.get("collision_system"),
        device=raw.get("device", "cpu"),
        render=raw.get("render", 0),
        seed=raw.get("seed", 0),
        progress=bool(raw.get("progress", True)),
        decode=raw.get("decode", "sample"),
        temperature=raw.get("temperature", 1.0),
        mask=raw.get("mask", "valid"),
        shield=raw.get("shield", "none"),
        suite_options=dict(options or {}),
    )


@hydra.main(config_path=config_dir("evaluate"), config_name="evaluate", version_base="1.3")
def main(raw: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    from cramp.evaluation.runner import evaluate, write_outputs

    plain = OmegaConf.to_container(raw, resolve=True)
    config = build_config(plain)
    problems = config.problems()
    if problems:
        print("invalid evaluation config:\n  - " + "\n  - ".join(problems), file=sys.stderr)
        sys.exit(EXIT_CONFIG)
    try:
        result = evaluate(config)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(EXIT_CONFIG)
    out = HydraConfig.get().runtime.output_dir
    written = write_outputs(result, out)
    print(f"wrote {written['dir']}: episodes.jsonl, episodes.csv, summary.csv, table.md, "
          f"{len(written['plots'])} plots, {len(written['renders'])} renders")


if __name__ == "__main__":
    main()
