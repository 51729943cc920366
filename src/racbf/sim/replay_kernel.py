"""Compiled passes of one log-replay step (:class:`racbf.sim.log_traffic.LogTraffic`).

The replay steps every path driver at once; around the compiled projection
(:mod:`racbf.sim.path_kernel`) and the IDM accelerations, a step used to be two dozen numpy
operations on arrays of a few tens of drivers, each costing more than its arithmetic. Here
they are three passes: which drivers move and which start, the moving drivers' inputs, and
their step along the path (:func:`drive`: each one's leader, its IDM acceleration and the
step, in one call); a fourth reads the agents present at an instant, the log's
interpolated between its two samples (:func:`racbf.sim.log_traffic.interpolate_states`) and the
live drivers' own. No fast-math: every value is rounded as the numpy expressions it
replaces round it (``np.maximum``'s choice included); sines, cosines, ``arctan2`` and ``hypot``
stay numpy's.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from racbf.agents.route_kernel import idm_many, nearest_leaders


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


@numba.njit(cache=True)
def drive(pairs, leaders, idm, moving, v_m, limit, s, v, done, length, dt, dt_sq, accel_floor):
    """Each moving driver's leader (:func:`racbf.agents.route_kernel.nearest_leaders` of the
    ``pairs``: row, agent, s, lateral, sin_rel, cos_rel, with the ``leaders`` arguments
    s_driver, extents, others, other extents, leader range and corridor margin), its IDM
    acceleration toward ``limit`` (:func:`racbf.agents.route_kernel.idm_many`, ``idm`` its
    parameters from a_max to square) and its :func:`advance`, the same numbers as the three
    calls one after the other."""
    has, gap, speed = nearest_leaders(moving.shape[0], *pairs, *leaders)
    acc = idm_many(v_m, limit, has, gap, speed, *idm)
    advance(moving, acc, v_m, s, v, done, length, dt, dt_sq, accel_floor)


@numba.njit(cache=True)
def log_agents(log_states, log_valid, i, w, exact, rows, active, done, driver_states, ego_index):
    """:func:`present_agents` of the log's agents at an instant, interpolated here: the same
    rows and numbers as :func:`racbf.sim.log_traffic.interpolate_states` (``log_states
    [A, T, 4]``, ``log_valid [A, T]``; sample ``i``, or ``i`` and ``i + 1`` at weight ``w``
    unless ``exact``) followed by :func:`present_agents`, and only the present agents' states
    are formed. Returns their rows ``[N]`` int64 and states ``[N, 4]``."""
    agents = log_states.shape[0]
    valid = np.empty(agents, np.bool_)
    for a in range(agents):
        valid[a] = log_valid[a, i] if exact else (log_valid[a, i] and log_valid[a, i + 1])
    driver = np.full(agents, -1, np.int64)
    for k in range(rows.shape[0]):
        live = active[k] and not done[k]
        valid[rows[k]] = live
        driver[rows[k]] = k if live else -1
    valid[ego_index] = False
    count = 0
    for a in range(agents):
        count += valid[a]
    idx = np.empty(count, np.int64)
    out = np.empty((count, 4))
    k = 0
    for a in range(agents):
        if not valid[a]:
            continue
        idx[k] = a
        if driver[a] >= 0:
            for c in range(4):
                out[k, c] = driver_states[driver[a], c]
        elif exact:
            for c in range(4):
                out[k, c] = log_states[a, i, c]
        else:  # s0 + w (s1 - s0); the heading by its wrapped change (geometry.wrap_angle)
            for c in range(3):
                out[k, c] = log_states[a, i, c] + w * (
                    log_states[a, i + 1, c] - log_states[a, i, c]
                )
            turn = log_states[a, i + 1, 3] - log_states[a, i, 3]
            out[k, 3] = log_states[a, i, 3] + w * ((turn + math.pi) % (2.0 * math.pi) - math.pi)
        k += 1
    return idx, out
