"""Array indexing helpers shared by the env's numba kernels."""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["unsigned"]


@numba.njit(cache=True, inline="always")
def unsigned(index: int) -> np.uint64:
    """An index as unsigned: numba then skips its negative-index wrap-around, two instructions
    on every array access (it made up a fifth of the observation kernel, and a 3-d indexed,
    signed collision kernel was 6x slower; docs/performance.md). Only for indices that are
    non-negative by construction."""
    return np.uint64(index)
