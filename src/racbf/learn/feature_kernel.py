"""Compiled γ features of gathered pairs, both views in one pass (numpy inputs).

:func:`racbf.learn.features.state_pair_features` on numpy arrays runs this: the state, lane and
type columns of :func:`racbf.learn.spec.relative_features` and
:func:`racbf.learn.features._lane_columns`, row by row, with the same operations in the same
order (no fast-math), so each entry is rounded as the numpy expressions round it. The torch
path (training, a run's γ) keeps the tensor expressions.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from racbf.barrier_kernel import kernel_array
from racbf.learn.spec import LANE_FEATURES, STATE_FEATURES, TYPE_CLASSES, ModelConfig

_STATE = len(STATE_FEATURES)
_LANE = len(LANE_FEATURES)
_TYPES = len(TYPE_CLASSES)


def pair_columns(
    x_i: np.ndarray,
    x_j: np.ndarray,
    config: ModelConfig,
    matches: tuple[tuple, tuple] | None,
    types: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray:
    """``[2P, F]`` float64: rows [0, P) the pairs seen from i, rows [P, 2P) seen from j; the
    state columns, then the lane columns when ``matches`` (found, lane heading rad, lateral
    offset m; each ``[P]``, of i and of j) are given, then the one-hot types of i and j when
    ``types`` (``[P, 3]`` each) are. ``x_i``, ``x_j``: ``[P, 4]`` (x, y m, v m/s, θ rad)."""
    count = x_i.shape[0]
    lanes, typed = matches is not None, types is not None
    width = _STATE + _LANE * lanes + 2 * _TYPES * typed
    out = np.empty((2 * count, width))
    zero, none = np.zeros(count), np.zeros((count, _TYPES))
    m_i, m_j = matches if matches is not None else ((zero,) * 3, (zero,) * 3)
    t_i, t_j = types if types is not None else (none, none)
    found_i, phi_i, off_i = (kernel_array(a, np.float64) for a in m_i)
    found_j, phi_j, off_j = (kernel_array(a, np.float64) for a in m_j)
    _pair_columns(
        kernel_array(x_i, np.float64),
        kernel_array(x_j, np.float64),
        found_i,
        phi_i,
        off_i,
        found_j,
        phi_j,
        off_j,
        kernel_array(t_i, np.float64),
        kernel_array(t_j, np.float64),
        float(config.position_scale),
        float(config.speed_scale),
        lanes,
        typed,
        out,
    )
    return out


@numba.njit(cache=True)
def _pair_columns(
    x_i, x_j, found_i, phi_i, off_i, found_j, phi_j, off_j, t_i, t_j, ps, ss, lanes, typed, out
):
    count = x_i.shape[0]
    for r in range(2 * count):
        p = r % count
        mine = r < count  # seen from i: (first, second) = (i, j); else (j, i)
        a = x_i[p] if mine else x_j[p]
        o = x_j[p] if mine else x_i[p]
        gx, gy = o[0] - a[0], o[1] - a[1]
        c, s = math.cos(a[3]), math.sin(a[3])
        dtheta = o[3] - a[3]
        out[r, 0] = a[2] / ss
        out[r, 1] = (c * gx + s * gy) / ps
        out[r, 2] = (-s * gx + c * gy) / ps
        out[r, 3] = o[2] / ss
        out[r, 4] = math.sin(dtheta)
        out[r, 5] = math.cos(dtheta)
        col = _STATE
        if lanes:
            fa, pa, la = (
                (found_i[p], phi_i[p], off_i[p]) if mine else (found_j[p], phi_j[p], off_j[p])
            )
            fo, po, lo = (
                (found_j[p], phi_j[p], off_j[p]) if mine else (found_i[p], phi_i[p], off_i[p])
            )
            cl, sl = math.cos(pa), math.sin(pa)
            rel_a, rel_lanes = a[3] - pa, po - pa
            out[r, col] = fa
            out[r, col + 1] = math.sin(rel_a)
            out[r, col + 2] = math.cos(rel_a)
            out[r, col + 3] = la / ps
            out[r, col + 4] = (cl * gx + sl * gy) / ps
            out[r, col + 5] = (-sl * gx + cl * gy) / ps
            out[r, col + 6] = fo
            out[r, col + 7] = lo / ps
            out[r, col + 8] = math.sin(rel_lanes)
            out[r, col + 9] = math.cos(rel_lanes)
            col += _LANE
        if typed:
            first = t_i[p] if mine else t_j[p]
            second = t_j[p] if mine else t_i[p]
            for k in range(_TYPES):
                out[r, col + k] = first[k]
                out[r, col + _TYPES + k] = second[k]
