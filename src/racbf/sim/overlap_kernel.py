"""Compiled separating-axis test of the ego's box against its neighbours' (the collision metric).

:func:`separation` is the largest gap along the four edge normals of two oriented boxes: it is
the largest edge offset of the exact test (:func:`racbf.geometry.box_signed_distance`, negative
where the boxes overlap), up to rounding far below :data:`MARGIN_M`. :func:`first_overlap`
decides from it where every box is apart or overlapping by more than that margin.
"""

from __future__ import annotations

import numba
import numpy as np

MARGIN_M = 1e-6  # boxes separated (or overlapping) by more need no exact test, m
UNDECIDED = -2  # :func:`first_overlap`: a box within the margin (or NaN), for the exact test


@numba.njit(cache=True)
def _gap(
    x: float,
    y: float,
    ci: float,
    si: float,
    ai: float,
    bi: float,
    state: np.ndarray,
    aj: float,
    bj: float,
) -> float:
    """The largest gap between the ego's box (at x, y, heading cos ci / sin si, half length and
    width ai, bi) and one box (state (x, y, v, θ), half length and width aj, bj), m."""
    cj, sj = np.cos(state[3]), np.sin(state[3])
    dx, dy = state[0] - x, state[1] - y
    cos_ij, sin_ij = abs(ci * cj + si * sj), abs(ci * sj - si * cj)  # of the angle between
    return max(
        abs(dx * ci + dy * si) - ai - aj * cos_ij - bj * sin_ij,
        abs(dy * ci - dx * si) - bi - aj * sin_ij - bj * cos_ij,
        abs(dx * cj + dy * sj) - aj - ai * cos_ij - bi * sin_ij,
        abs(dy * cj - dx * sj) - bj - ai * sin_ij - bi * cos_ij,
    )


@numba.njit(cache=True)
def separation(
    ego: np.ndarray, extent: np.ndarray, states: np.ndarray, extents: np.ndarray
) -> np.ndarray:
    """The largest separating-axis gap ``[N]`` (m) between the ego's box (``ego [4]``,
    ``extent [2]``) and each box ``states [N, 4]``, ``extents [N, 2]``: positive where they are
    apart (by at least that), negative where they overlap; NaN where a number is not finite."""
    ci, si = np.cos(ego[3]), np.sin(ego[3])
    finite = np.isfinite(ego).all() and np.isfinite(extent).all()
    out = np.empty(len(states))
    for j in range(len(states)):
        out[j] = _gap(
            ego[0],
            ego[1],
            ci,
            si,
            0.5 * extent[0],
            0.5 * extent[1],
            states[j],
            0.5 * extents[j, 0],
            0.5 * extents[j, 1],
        )
        if not (finite and np.isfinite(states[j]).all() and np.isfinite(extents[j]).all()):
            out[j] = np.nan
    return out


@numba.njit(cache=True)
def first_overlap(
    ego: np.ndarray, extent: np.ndarray, states: np.ndarray, extents: np.ndarray
) -> int:
    """The first box overlapping the ego's by more than :data:`MARGIN_M`, -1 where every box
    is apart by more than that, else :data:`UNDECIDED` (for the exact test)."""
    gaps = separation(ego, extent, states, extents)
    first = -1
    for j in range(len(gaps)):
        if not abs(gaps[j]) > MARGIN_M:
            return UNDECIDED
        if gaps[j] < 0.0 and first < 0:
            first = j
    return first
