"""``python -m cramp.report FOLDER[=LABEL] [FOLDER[=LABEL] ...] [--out FILE.md]``: the paper-layout
tables of several ``python -m cramp.evaluate`` output folders side by side
(`cramp.evaluation.report`, docs/evaluation.md "Combining runs").

Exit status: 0 done; 2 a folder that cannot be read or folders that cannot be combined.
"""

from __future__ import annotations

import sys

from cramp.evaluation.report import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
