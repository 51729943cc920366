"""Compiled passes of one :class:`racbf.agents.safety.SafetyFilter` step over its small arrays.

A step of one ego has tens of numbers per array, where numpy's per-call cost is more than the
arithmetic. No fast-math: each value is rounded as the numpy expressions it replaces round it.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _pair_values(b, n, packed, pairs, alpha, h, share):
    for r in range(pairs):
        h[b[r], n[r]] = packed[r, 0]
        share[b[r], n[r]] = 0.5 * (alpha * packed[r, 0] + packed[r, 9])


def pair_values(
    b: np.ndarray, n: np.ndarray, packed: np.ndarray, pairs: int, alpha: float, shape: tuple
) -> tuple[np.ndarray, np.ndarray]:
    """h and the even share ½(α h + L_f h), ``shape`` = (B, N), of the first ``pairs`` rows of a
    row table (slots ``b``, ``n`` int64 ``[≥ pairs]``, packed terms float64 ``[≥ pairs, 10]``),
    +inf at every other slot."""
    h, share = np.full(shape, np.inf), np.full(shape, np.inf)
    _pair_values(b, n, packed, pairs, float(alpha), h, share)
    return h, share
