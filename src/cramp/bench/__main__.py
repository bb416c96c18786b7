"""Dispatch ``python -m cramp.bench <suite> [options]`` to the suite's ``main(argv)``."""

from __future__ import annotations

import importlib
import sys

SUITES = {
    "env": "cramp.bench.env",
    "expert": "cramp.bench.expert",
    "train": "cramp.bench.train",
    "shield": "cramp.bench.shield",
    "crowd": "cramp.bench.crowd",
    "policy": "cramp.bench.policy",
    "model": "cramp.bench.model",
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in {"-h", "--help"} or argv[0] not in SUITES:
        known = ", ".join(SUITES)
        print(f"usage: python -m cramp.bench {{{known}}} [options]  (suite --help for options)")
        return 0 if argv and argv[0] in {"-h", "--help"} else 2
    module = importlib.import_module(SUITES[argv[0]])
    return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
