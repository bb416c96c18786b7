"""The old name of :mod:`cramp.bench.model` (``python -m cramp.models.timing [PRESET ...]``).

The timing needs the env and the loss, which sit above the models, so it moved to the benchmarks
(``python -m cramp.bench model``); this module only forwards to it. It is the one upward import
left in `cramp.models` (tests/test_import_direction.py lists it as a known exception).
"""

from __future__ import annotations

from cramp.bench.model import main, time_model

__all__ = ["main", "time_model"]

if __name__ == "__main__":
    raise SystemExit(main())
