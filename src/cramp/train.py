"""``python -m cramp.train [group=option ...] [key=value ...]``: train a CRAMP policy.

Hydra composes ``conf/config.yaml`` (packaged as ``cramp/conf`` in wheels); the run directory
is ``hydra.run.dir`` (printed first) and checkpoints go to ``<run dir>/checkpoints/``
(``latest.pt`` is the newest valid one). SIGINT/SIGTERM write a final checkpoint and exit 0.
Progress bars go to stderr on a terminal, headline and library lines through the ``cramp``
loggers; ``CRAMP_QUIET=1`` leaves only warnings and errors (:mod:`cramp.training.console`).
See docs/training.md.

Exit status: 0 finished or stopped cleanly; 2 a user error: an invalid command line or config
(every problem listed, one line each, unknown keys with the known ones, with or without ``+``;
no traceback), an unusable ``pretrain.init_from``; 3 a collector worker died or hung.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig

from cramp.config_tree import config_dir

EXIT_CONFIG = 2
EXIT_WORKER = 3


def _has_checkpoints(directory: Path) -> bool:
    from cramp.training import checkpoint as ckpt

    return (directory / ckpt.LATEST_NAME).exists() or bool(ckpt.step_checkpoints(directory))


def checkpoint_problems(source: Any, resume: Any, checkpoints: Path | None) -> list[str]:
    """``pretrain.init_from`` (``source``) must name a loadable checkpoint, unless a resumed
    run has checkpoints of its own in ``checkpoints`` (they win over it). One line each."""
    if not isinstance(source, str) or not source:
        return []  # null, or a wrong type that build_config reports
    if resume is True and checkpoints is not None and _has_checkpoints(checkpoints):
        return []
    from cramp.policy.checkpoint import CheckpointError, load
    from cramp.policy.loading import resolve_checkpoint

    try:
        load(resolve_checkpoint(source))
    except (CheckpointError, OSError) as err:
        return [f"pretrain.init_from: {str(err).splitlines()[0]}"]
    return []


def _raw_problems(raw: Any, run_dir: Path | None) -> list[str]:
    """Every problem of a composed config: `build_config`'s and `checkpoint_problems`."""
    from omegaconf import OmegaConf

    from cramp.training.config import ConfigError, build_config

    if not isinstance(raw, dict):
        raw = OmegaConf.to_container(raw, resolve=True)
    try:
        build_config(raw)
        problems: list[str] = []
    except ConfigError as err:
        problems = list(err.problems)
    pre = raw.get("pretrain") if isinstance(raw.get("pretrain"), dict) else {}
    folder = raw.get("checkpoint") if isinstance(raw.get("checkpoint"), dict) else {}
    checkpoints = None
    if run_dir is not None and isinstance(folder.get("dir", "checkpoints"), str):
        checkpoints = run_dir / folder.get("dir", "checkpoints")
    return problems + checkpoint_problems(pre.get("init_from"), raw.get("resume"), checkpoints)


def _check_composed(composed: Any) -> list[str]:
    return _raw_problems(composed, None)


def _refuse(problems: Sequence[str]) -> None:
    from cramp.training.config import ConfigError

    print(ConfigError(list(problems)), file=sys.stderr, flush=True)
    sys.exit(EXIT_CONFIG)


def _log_warnings() -> None:
    """The console of a run (:mod:`cramp.training.console`): the ``cramp`` loggers print plain
    lines (INFO and up; WARNING and up with ``CRAMP_QUIET=1``) and Python warnings (e.g. "no
    valid checkpoint, starting fresh") go to the ``cramp`` logger as one line each, without
    the source line ``warnings`` would print under them."""
    import warnings

    from cramp.training.console import setup_logging

    log = setup_logging()

    def show(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ARG001
        text = str(message)
        if category not in (UserWarning, RuntimeWarning):
            text = f"{category.__name__}: {text}"
        log.warning("%s", text)

    warnings.showwarning = show


def _exit_now(status: int) -> None:
    """Exit with ``status`` once the exit handlers ran (log files flushed, multiprocessing's
    finalizers and joins of the already stopped workers), skipping the interpreter's teardown
    of torch and the other large modules: after a worker died the run is over, and that
    teardown alone took seconds on a loaded machine."""
    import atexit
    import logging
    import os

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    try:
        atexit._run_exitfuncs()
    finally:
        logging.shutdown()
        os._exit(status)


@hydra.main(config_path=config_dir(), config_name="config", version_base="1.3")
def main(raw: DictConfig) -> int:
    from hydra.core.hydra_config import HydraConfig

    from cramp.policy.checkpoint import CheckpointError
    from cramp.training.collectors import CollectorWorkerError, apply_learner_threads
    from cramp.training.config import ConfigError, build_config
    from cramp.training.console import quiet_requested
    from cramp.training.loop import run_training

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if not quiet_requested():
        print(f"run directory: {run_dir}", flush=True)
    _log_warnings()
    problems = _raw_problems(raw, run_dir)
    if problems:
        _refuse(problems)
    cfg = build_config(raw)
    apply_learner_threads(cfg)
    try:
        status = run_training(cfg, run_dir)
    except ConfigError as err:
        _refuse(err.problems)
    except CheckpointError as err:
        print(f"error: {str(err).splitlines()[0]}", file=sys.stderr, flush=True)
        sys.exit(EXIT_CONFIG)
    except CollectorWorkerError as err:
        print(f"error: {err}", file=sys.stderr, flush=True)
        _exit_now(EXIT_WORKER)
    if status != 0:
        sys.exit(status)
    # A clean finish returns: under a Hydra multirun, sys.exit(0) would end the whole sweep
    # (basic launcher) or leave a submitit job without its result file.
    return status


def cli(argv: Sequence[str] | None = None) -> None:
    """The command line: refuse a bad command line with every problem at once (exit 2),
    then run `main` under Hydra."""
    from cramp.evaluation.config import override_problems

    args = sys.argv[1:] if argv is None else list(argv)
    problems = override_problems(config_dir(), "config", args, _check_composed)
    if problems:
        _refuse(problems)
    main()


if __name__ == "__main__":
    cli()
