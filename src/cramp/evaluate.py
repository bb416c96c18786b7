"""``python -m cramp.evaluate [key=value ...]``: evaluate planners on a benchmark suite under
the paper's protocol (Paper IV) and write records, tables, plots and animations.

Hydra composes ``conf/evaluate/evaluate.yaml`` (packaged as ``cramp/conf`` in wheels); every
key is a command-line override, e.g. ``python -m cramp.evaluate suite=table1 planner=lacam limit=5``
or ``planner=[policy,lacam] checkpoint=outputs/run/checkpoints/latest.pt render=2``. Outputs
go to ``out`` (default ``eval/<suite>/<date_time>``). See docs/evaluation.md.

Exit status: 0 done; 2 a user error: an invalid command line or configuration (every problem
listed, one line each: unknown keys with the known ones, with or without ``+``, bad values, a
missing or unusable ``checkpoint=``), no traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import hydra
from omegaconf import DictConfig, OmegaConf

from cramp.config_tree import config_dir

EXIT_CONFIG = 2


def build_config(raw: dict[str, Any]) -> Any:
    """An `EvaluationConfig` from the composed config (a plain dict)."""
    from cramp.evaluation.config import EvaluationConfig

    planners = raw.get("planner")
    planners = [planners] if isinstance(planners, str) else list(planners or [])
    suite: Any = raw.get("suite")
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
        guidance=raw.get("guidance", 0.0),
        suite_options=dict(options or {}),
    )


def known_keys() -> dict[str, Any]:
    """The keys of ``conf/evaluate/evaluate.yaml`` (the suite blocks with their own keys)."""
    import yaml

    text = (Path(config_dir("evaluate")) / "evaluate.yaml").read_text(encoding="utf-8")
    tree = yaml.safe_load(text)
    return {key: value for key, value in tree.items() if key != "hydra"}


def unknown_key_problems(raw: dict[str, Any]) -> list[str]:
    """One line per key of ``raw`` that ``evaluate.yaml`` does not have, listing the known ones
    (Hydra accepts any ``+key=value``)."""
    known = known_keys()
    out = []
    for key in sorted(k for k in raw if k != "hydra"):
        if key not in known:
            out.append(f"{key}: unknown key (known keys: {', '.join(sorted(known))})")
        elif isinstance(known[key], dict) and isinstance(raw[key], dict):
            inner = known[key]
            for sub in sorted(set(raw[key]) - set(inner)):
                out.append(f"{key}.{sub}: unknown key (known keys of {key}: "
                           f"{', '.join(sorted(inner))})")
    return out


def checkpoint_problems(config: Any) -> list[str]:
    """``planner=policy`` needs a checkpoint that loads (the shipped policy when null)."""
    if "policy" not in config.planners:
        return []
    if isinstance(config.checkpoint, str) and not config.checkpoint.strip():
        return []  # reported by EvaluationConfig.problems
    from cramp.policy.checkpoint import CheckpointError
    from cramp.policy.loading import load_policy

    try:
        load_policy(config.checkpoint, 1)
    except (CheckpointError, OSError, ValueError) as err:
        where = "checkpoint" if config.checkpoint is not None else "checkpoint (null: shipped)"
        return [f"{where}: {str(err).strip().splitlines()[0]}"]
    return []


def evaluation_problems(raw: dict[str, Any]) -> list[str]:
    """Every problem of a composed evaluation config (a plain dict), one line each."""
    problems = unknown_key_problems(raw)
    try:
        config = build_config(raw)
    except (TypeError, ValueError) as err:
        return [*problems, str(err)]
    # Loading the checkpoint needs torch (seconds), but a user fixing one problem at a time
    # would otherwise meet a bad checkpoint= only after every other problem was fixed.
    return problems + config.problems() + checkpoint_problems(config)


def _refuse(problems: Sequence[str]) -> None:
    print("invalid evaluation config:\n  - " + "\n  - ".join(problems), file=sys.stderr,
          flush=True)
    sys.exit(EXIT_CONFIG)


def _plain(composed: Any, *, resolve: bool) -> dict[str, Any]:
    """The composed config (a DictConfig) as a plain dict."""
    return cast(dict[str, Any], OmegaConf.to_container(composed, resolve=resolve))


def _check_composed(composed: Any) -> list[str]:
    return evaluation_problems(_plain(composed, resolve=False))


def _use_inference_threads() -> None:
    """One torch thread for this process (and each planner worker) unless
    ``CRAMP_TORCH_THREADS`` says otherwise: intra-op threads only slow the small policy steps
    down, badly so on a busy machine (:mod:`cramp.policy.threads`)."""
    import torch

    from cramp.policy.threads import inference_threads

    try:
        torch.set_num_threads(inference_threads())
    except ValueError as err:
        _refuse([str(err)])


@hydra.main(config_path=config_dir("evaluate"), config_name="evaluate", version_base="1.3")
def main(raw: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    from cramp.evaluation.runner import evaluate, write_outputs
    from cramp.policy.checkpoint import CheckpointError

    plain = _plain(raw, resolve=True)
    problems = evaluation_problems(plain)
    if problems:
        _refuse(problems)
    config = build_config(plain)
    _use_inference_threads()
    try:
        result = evaluate(config)
    except (ValueError, OSError, CheckpointError) as error:
        print(f"error: {str(error).strip().splitlines()[0]}", file=sys.stderr, flush=True)
        sys.exit(EXIT_CONFIG)
    out = HydraConfig.get().runtime.output_dir
    written = write_outputs(result, out)
    if config.limit is not None:
        from cramp.evaluation.report import mark_quick_look

        mark_quick_look(written["dir"])
    print(f"wrote {written['dir']}: episodes.jsonl, episodes.csv, summary.csv, table.md, "
          f"{len(written['plots'])} plots, {len(written['renders'])} renders")


def cli(argv: Sequence[str] | None = None) -> None:
    """The command line: refuse a bad command line with every problem at once (exit 2),
    then run `main` under Hydra."""
    from cramp.evaluation.config import override_problems

    args = sys.argv[1:] if argv is None else list(argv)
    problems = override_problems(config_dir("evaluate"), "evaluate", args, _check_composed)
    if problems:
        _refuse(problems)
    main()


if __name__ == "__main__":
    cli()
