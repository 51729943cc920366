"""Compiled kernels on routes: a point at an arc length, the speed preview and the leaders
(:mod:`racbf.agents.nominal`), and the log replay's path drivers all at once
(:mod:`racbf.sim.log_traffic`); the projection onto one polyline is
:func:`racbf.data.polyline_kernel.project_points`.

Several paths are packed into one polyline array (``points [P, 2]``, ``arc [P]``, path ``d``'s
points ``offsets[d] : offsets[d + 1]``). The kernels do only the arithmetic of
:meth:`racbf.data.route.Route.point_at`, :meth:`~racbf.data.route.Route.project`,
:func:`racbf.agents.nominal.leader_gap` and :func:`racbf.agents.nominal.desired_speed` (the
same operations in the same order, so the same float64 results); the angles (arctan2, sin,
cos) are left to numpy between the kernels. :func:`idm_many` is
:func:`racbf.agents.nominal.idm_acceleration` of many drivers, its powers libm's ``pow`` as
Python's float power takes them.
"""

from __future__ import annotations

import numba
import numpy as np

from racbf.data.polyline_kernel import interp as _interp
from racbf.data.polyline_kernel import project_points

__all__ = [
    "idm_many",
    "nearest_leaders",
    "path_poses",
    "point_at",
    "preview_minimum",
    "project_points",
]


@numba.njit(cache=True)
def path_poses(
    points: np.ndarray, arc: np.ndarray, offsets: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each driver's point at arc length ``s [D]`` and its chord over s ± 0.5 m.

    Returns: positions ``[D, 2]`` and chords ``[D, 2]`` (the heading is their arctan2).
    """
    count = len(s)
    xy = np.empty((count, 2))
    chord = np.empty((count, 2))
    for d in range(count):
        lo, hi = offsets[d], offsets[d + 1]
        xp = arc[lo:hi]
        px, py = points[lo:hi, 0], points[lo:hi, 1]
        xy[d, 0] = _interp(s[d], xp, px)
        xy[d, 1] = _interp(s[d], xp, py)
        chord[d, 0] = _interp(s[d] + 0.5, xp, px) - _interp(s[d] - 0.5, xp, px)
        chord[d, 1] = _interp(s[d] + 0.5, xp, py) - _interp(s[d] - 0.5, xp, py)
    return xy, chord


@numba.njit(cache=True)
def nearest_leaders(
    count: int,
    row: np.ndarray,
    agent: np.ndarray,
    s: np.ndarray,
    lateral: np.ndarray,
    sin_rel: np.ndarray,
    cos_rel: np.ndarray,
    s_driver: np.ndarray,
    extents: np.ndarray,
    others: np.ndarray,
    other_extents: np.ndarray,
    leader_range: float,
    corridor_margin: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each driver's nearest agent ahead in its corridor (``leader_gap``'s rule) from the pairs
    of :func:`racbf.sim.path_kernel.project_leaders` (``sin_rel``/``cos_rel``: of the agent's heading relative to the
    path there).

    Args:
        count: K drivers; s_driver ``[K]`` their arc lengths; extents ``[K, 2]`` their boxes.
    Returns: has_leader ``[K]``, bumper gap ``[K]`` m, the leader's speed along the path
        ``[K]`` m/s.
    """
    has = np.zeros(count, np.bool_)
    gap = np.zeros(count)
    speed = np.zeros(count)
    best = np.full(count, np.inf)
    for n in range(len(row)):
        k, j = row[n], agent[n]
        half_l, half_w = 0.5 * other_extents[j, 0], 0.5 * other_extents[j, 1]
        across = np.abs(half_l * sin_rel[n]) + np.abs(half_w * cos_rel[n])
        ahead = s[n] - s_driver[k]
        inside = (
            ahead > 0.0
            and ahead < leader_range
            and np.abs(lateral[n]) < 0.5 * extents[k, 1] + across + corridor_margin
        )
        if inside and (not has[k] or ahead < best[k]):
            along = np.abs(half_l * cos_rel[n]) + np.abs(half_w * sin_rel[n])
            has[k], best[k] = True, ahead
            gap[k] = ahead - 0.5 * extents[k, 0] - along
            speed[k] = others[j, 2] * cos_rel[n]
    return has, gap, speed


@numba.njit(cache=True)
def point_at(points: np.ndarray, arc: np.ndarray, s: float) -> tuple[float, float]:
    """:meth:`racbf.data.route.Route.point_at`: the point ``(x, y)`` at arc length ``s`` of
    the polyline ``points [P, 2]`` (arc lengths ``arc [P]``), clamped to its ends."""
    return _interp(s, arc, points[:, 0]), _interp(s, arc, points[:, 1])


@numba.njit(cache=True)
def preview_minimum(
    arc: np.ndarray, cap_sq: np.ndarray, start: float, stop: float, decel2: float
) -> tuple[bool, float]:
    """Whether a point lies in ``start ≤ arc[i] ≤ stop`` (``arc [P]`` increasing, start not
    NaN) and the least ``cap_sq[i] + decel2 · (arc[i] − start)`` over those points (NaN where
    a term is NaN): the preview of :func:`racbf.agents.nominal.desired_speed`."""
    lo = np.searchsorted(arc, start, side="left")
    hi = np.searchsorted(arc, stop, side="right")
    best = np.inf
    for i in range(lo, hi):
        value = cap_sq[i] + decel2 * (arc[i] - start)
        if np.isnan(value):
            return True, value
        if i == lo or value < best:
            best = value
    return bool(hi > lo), best


@numba.njit(cache=True)
def idm_many(
    v: np.ndarray,
    v0: np.ndarray,
    has_leader: np.ndarray,
    gap: np.ndarray,
    v_lead: np.ndarray,
    a_max: float,
    decel: float,
    delta: float,
    min_gap: float,
    headway: float,
    floor: float,
    square: float,
) -> np.ndarray:
    """IDM accelerations ``[K]`` of speeds ``v [K]``, desired speeds ``v0 [K]`` and, where
    ``has_leader [K]``, the leaders' gaps and speeds ``[K]``: ``floor`` at a gap ≤ 0.05 m.
    ``square`` is 2.0, an argument so that the compiler keeps it a power (libm's ``pow(x, 2)``
    is not always x·x); the other parameters as in
    :class:`racbf.agents.nominal.NominalConfig`."""
    out = np.empty(len(v))
    scale = 2.0 * np.sqrt(a_max * decel)
    for k in range(len(v)):
        speed = v[k] if v[k] >= 0.0 else 0.0  # noqa: FURB136  np.maximum's choice at ±0
        wanted = v0[k] if v0[k] >= 0.1 else 0.1  # noqa: FURB136
        acc = a_max * (1.0 - (speed / wanted) ** delta)
        if has_leader[k]:
            if gap[k] <= 0.05:
                acc = floor
            else:
                dynamic = v[k] * headway + v[k] * (v[k] - v_lead[k]) / scale
                s_star = min_gap + (dynamic if dynamic >= 0.0 else 0.0)  # noqa: FURB136
                acc -= a_max * (s_star / gap[k]) ** square
        out[k] = acc
    return out
