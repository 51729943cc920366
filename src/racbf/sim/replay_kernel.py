"""Compiled passes of one log-replay step (:class:`racbf.sim.log_traffic.LogTraffic`).

The replay steps every path driver at once; around the compiled projection
(:mod:`racbf.sim.path_kernel`) and the IDM accelerations, a step used to be two dozen numpy
operations on arrays of a few tens of drivers, each costing more than its arithmetic. Here
they are three passes: which drivers move and which start, the moving drivers' inputs, and
their step along the path. No fast-math: every value is rounded as the numpy expressions it
replaces round it (``np.maximum``'s choice included); sines, cosines, ``arctan2`` and ``hypot``
stay numpy's.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _maximum(x: float, y: float) -> float:
    """``np.maximum(x, y)`` of two floats: NaN if either is, else the larger (x on a tie)."""
    return x if (x >= y or math.isnan(x)) else y


@numba.njit(cache=True)
def moving_drivers(active, done, start_time, next_time):
    """The drivers that move this step (active, not done) ``[K]`` int64; in place, the ones
    whose start comes by ``next_time`` (s, within 1e-9) become active (they move from the
    next step on)."""
    count = 0
    for d in range(active.shape[0]):
        count += active[d] and not done[d]
    moving = np.empty(count, np.int64)
    k = 0
    for d in range(active.shape[0]):
        if active[d] and not done[d]:
            moving[k] = d
            k += 1
        elif not active[d] and not done[d] and next_time >= start_time[d] - 1e-9:
            active[d] = True
    return moving


@numba.njit(cache=True)
def moving_inputs(moving, states, s, extents, v, limit, corridor_margin):
    """The moving drivers' positions ``[K, 2]``, arc lengths, half widths + ``corridor_margin``
    (m), extents ``[K, 2]``, speeds and desired speeds ``[K]``."""
    count = moving.shape[0]
    xy, ext = np.empty((count, 2)), np.empty((count, 2))
    s_m, half, v_m, limit_m = np.empty(count), np.empty(count), np.empty(count), np.empty(count)
    for k in range(count):
        d = moving[k]
        xy[k, 0], xy[k, 1] = states[d, 0], states[d, 1]
        s_m[k] = s[d]
        half[k] = 0.5 * extents[d, 1] + corridor_margin
        ext[k, 0], ext[k, 1] = extents[d, 0], extents[d, 1]
        v_m[k], limit_m[k] = v[d], limit[d]
    return xy, s_m, half, ext, v_m, limit_m


@numba.njit(cache=True)
def advance(moving, acc, v_m, s, v, done, length, dt, dt_sq, accel_floor):
    """In place, each moving driver's step of dt (s) along its path: a = max(IDM ``acc``, −v/dt,
    ``accel_floor``), s += v dt + ½ a dt² (``dt_sq`` = dt**2), v = max(v + a dt, 0), done when
    s reaches the path's ``length``."""
    for k in range(moving.shape[0]):
        d = moving[k]
        a = _maximum(_maximum(acc[k], -v_m[k] / dt), accel_floor)
        s[d] = s[d] + (v_m[k] * dt + 0.5 * a * dt_sq)
        v[d] = _maximum(v_m[k] + a * dt, 0.0)
        done[d] = s[d] >= length[d]


@numba.njit(cache=True)
def present_agents(states, valid, rows, active, done, driver_states, ego_index):
    """The agents present at one instant: the live drivers' states written over the log's
    (``states [A, 4]``, ``valid [A]``, both in place), the ego's row dropped. Returns their
    rows ``[N]`` int64 and states ``[N, 4]`` (a copy)."""
    for k in range(rows.shape[0]):
        live = active[k] and not done[k]
        valid[rows[k]] = live
        if live:
            for c in range(4):
                states[rows[k], c] = driver_states[k, c]
    valid[ego_index] = False
    count = 0
    for a in range(valid.shape[0]):
        count += valid[a]
    idx = np.empty(count, np.int64)
    out = np.empty((count, 4))
    k = 0
    for a in range(valid.shape[0]):
        if valid[a]:
            idx[k] = a
            for c in range(4):
                out[k, c] = states[a, c]
            k += 1
    return idx, out
