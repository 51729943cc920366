"""Compiled checks of small float arrays at an API boundary: every entry finite, sizes > 0.

numpy spends a few µs on each ``np.isfinite(a).all()`` of a handful of numbers, more than the
test itself; a filter step checks several arrays. These functions answer in a compiled pass
per array and say only whether a check fails, so a caller runs its own per-array checks (and
their error messages) only then.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _finite(a: np.ndarray) -> bool:
    for value in a.flat:
        if not math.isfinite(value):
            return False
    return True


@numba.njit(cache=True)
def _positive(a: np.ndarray) -> bool:
    for value in a.flat:
        if not value > 0.0:
            return False
    return True


def any_fault(finite: tuple[np.ndarray, ...], positive: tuple[np.ndarray, ...] = ()) -> bool:
    """Whether some entry of the float arrays ``finite`` is NaN or ±inf, or some entry of the
    float arrays ``positive`` is not > 0 (NaN included)."""
    for a in finite:
        if not _finite(a):
            return True
    for a in positive:
        if not _positive(a):
            return True
    return False


def all_finite(*arrays: np.ndarray) -> bool:
    """Whether every entry of the float arrays is finite."""
    for a in arrays:
        if not _finite(a):
            return False
    return True
