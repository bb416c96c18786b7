"""``python -m cramp.train [group=option ...] [key=value ...]``: train a CRAMP policy.

Hydra composes ``conf/config.yaml`` (packaged as ``cramp/conf`` in wheels); the run directory
is ``hydra.run.dir`` and checkpoints go to ``<run dir>/checkpoints/`` (``latest.pt`` is the
newest valid one). SIGINT/SIGTERM write a final checkpoint and exit 0. See docs/training.md.

Exit status: 0 finished or stopped cleanly; 2 invalid config (every problem listed); 3 a
collector worker died or hung.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from cramp.config_tree import config_dir

EXIT_CONFIG = 2
EXIT_WORKER = 3


def _register() -> None:
    from cramp.training.config import register_schema_defaults

    register_schema_defaults()


_register()


@hydra.main(config_path=config_dir(), config_name="config", version_base="1.3")
def main(raw: DictConfig) -> int:
    from hydra.core.hydra_config import HydraConfig

    from cramp.training.collectors import CollectorWorkerError
    from cramp.training.config import ConfigError, build_config
    from cramp.training.loop import run_training

    try:
        cfg = build_config(raw)
    except ConfigError as err:
        print(err, file=sys.stderr)
        sys.exit(EXIT_CONFIG)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        status = run_training(cfg, run_dir)
    except ConfigError as err:
        print(err, file=sys.stderr)
        sys.exit(EXIT_CONFIG)
    except CollectorWorkerError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_WORKER)
    if status != 0:
        sys.exit(status)
    # A clean finish returns: under a Hydra multirun, sys.exit(0) would end the whole sweep
    # (basic launcher) or leave a submitit job without its result file.
    return status


if __name__ == "__main__":
    main()
