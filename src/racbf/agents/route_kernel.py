"""Compiled kernels on routes: projection onto one polyline, a point at an arc length and the
speed preview (:mod:`racbf.agents.nominal`), and the log replay's path drivers all at once
(:mod:`racbf.sim.log_traffic`).

Several paths are packed into one polyline array (``points [P, 2]``, ``arc [P]``, path ``d``'s
points ``offsets[d] : offsets[d + 1]``). The kernels do only the arithmetic of
:meth:`racbf.data.route.Route.point_at`, :meth:`~racbf.data.route.Route.project`,
:func:`racbf.agents.nominal.leader_gap` and :func:`racbf.agents.nominal.desired_speed` (the
same operations in the same order, so the same float64 results); the angles (arctan2, sin,
cos) are left to numpy between the kernels. A projection skips the runs of :data:`BLOCK`
segments that cannot hold the closest one (their bounding box is further away).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _interp(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """``np.interp(x, xp, fp)`` for one x (numpy's formula: clamped, exact at a knot)."""
    n = len(xp)
    if x < xp[0]:
        return fp[0]
    if x >= xp[n - 1]:
        return fp[n - 1]
    j = np.searchsorted(xp, x, side="right") - 1
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    value = slope * (x - xp[j]) + fp[j]
    if np.isnan(value):
        value = slope * (x - xp[j + 1]) + fp[j + 1]
        if np.isnan(value) and fp[j] == fp[j + 1]:
            value = fp[j]
    return value


#: segments per bounding box of :func:`_boxes`
BLOCK = 16


@numba.njit(cache=True)
def _boxes(points: np.ndarray, lo: int, hi: int) -> tuple[np.ndarray, float]:
    """The bounding boxes ``[K, 4]`` (x_min, y_min, x_max, y_max) of the polyline
    ``points[lo:hi]`` cut into runs of :data:`BLOCK` segments (run k: segments
    ``lo + k·BLOCK`` on, up to the polyline's end), and the largest |coordinate| in it."""
    count = max(hi - 1 - lo, 0)
    boxes = np.empty(((count + BLOCK - 1) // BLOCK, 4))
    scale = 0.0
    for k in range(len(boxes)):
        first = lo + k * BLOCK
        last = min(first + BLOCK, hi - 1)
        x_min = x_max = points[first, 0]
        y_min = y_max = points[first, 1]
        for p in range(first + 1, last + 1):
            x_min, x_max = min(x_min, points[p, 0]), max(x_max, points[p, 0])
            y_min, y_max = min(y_min, points[p, 1]), max(y_max, points[p, 1])
        boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3] = x_min, y_min, x_max, y_max
        scale = max(scale, abs(x_min), abs(x_max), abs(y_min), abs(y_max))
    return boxes, scale


@numba.njit(cache=True)
def _segment_distance(points: np.ndarray, p: int, x: float, y: float) -> tuple[float, float]:
    """Squared distance from (x, y) to segment ``p`` (points p, p + 1) and the closest
    point's fraction t along it."""
    sx = points[p + 1, 0] - points[p, 0]
    sy = points[p + 1, 1] - points[p, 1]
    length_sq = max(sx * sx + sy * sy, 1e-12)
    rx, ry = x - points[p, 0], y - points[p, 1]
    t = min(max((rx * sx + ry * sy) / length_sq, 0.0), 1.0)
    cx = x - (points[p, 0] + t * sx)
    cy = y - (points[p, 1] + t * sy)
    return cx * cx + cy * cy, t


@numba.njit(cache=True)
def _box_distance(boxes: np.ndarray, k: int, x: float, y: float) -> float:
    """Squared distance from (x, y) to box k (0 inside): no point of its segments is nearer."""
    dx = max(boxes[k, 0] - x, x - boxes[k, 2], 0.0)
    dy = max(boxes[k, 1] - y, y - boxes[k, 3], 0.0)
    return dx * dx + dy * dy


@numba.njit(cache=True)
def _project(
    points: np.ndarray,
    arc: np.ndarray,
    lo: int,
    hi: int,
    boxes: np.ndarray,
    scale: float,
    x: float,
    y: float,
) -> tuple[float, float, float, float]:
    """(x, y) projected onto the polyline ``points[lo:hi]`` (its :func:`_boxes`): arc length
    s, signed lateral offset (left positive) and the closest segment's direction (dx, dy);
    its first closest segment on a tie.

    The segments are scanned in order, as one by one, but a run whose box is further than
    the nearest segment of the nearest box (by a margin far above the rounding of either
    distance) is skipped: none of its segments can be the first closest one.
    """
    near, near_box = np.inf, -1
    for k in range(len(boxes)):
        bound = _box_distance(boxes, k, x, y)
        if bound < near:
            near, near_box = bound, k
    reach = np.inf
    if near_box >= 0:
        upper = np.inf
        for p in range(lo + near_box * BLOCK, min(lo + (near_box + 1) * BLOCK, hi - 1)):
            upper = min(upper, _segment_distance(points, p, x, y)[0])
        margin = 1e-9 * (1.0 + scale + abs(x) + abs(y))
        reach = (np.sqrt(upper) + margin) ** 2
    best, best_dist, best_t = -1, 0.0, 0.0
    for k in range(len(boxes)):
        if _box_distance(boxes, k, x, y) > reach:
            continue
        for p in range(lo + k * BLOCK, min(lo + (k + 1) * BLOCK, hi - 1)):
            dist, t = _segment_distance(points, p, x, y)
            if best < 0 or dist < best_dist:
                best, best_dist, best_t = p, dist, t
    sx = points[best + 1, 0] - points[best, 0]
    sy = points[best + 1, 1] - points[best, 1]
    length_sq = max(sx * sx + sy * sy, 1e-12)
    rx, ry = x - points[best, 0], y - points[best, 1]
    cross = sx * ry - sy * rx
    return arc[best] + best_t * np.sqrt(length_sq), np.sign(cross) * np.sqrt(best_dist), sx, sy


@numba.njit(cache=True)
def project_points(
    points: np.ndarray, arc: np.ndarray, xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``xy [N, 2]`` projected onto the polyline ``points [P, 2]`` (arc lengths ``arc [P]``):
    s ``[N]``, lateral ``[N]`` and the closest segments' directions dx, dy ``[N]``."""
    count = len(xy)
    s, lateral = np.empty(count), np.empty(count)
    seg_x, seg_y = np.empty(count), np.empty(count)
    boxes, scale = _boxes(points, 0, len(points))
    for n in range(count):
        s[n], lateral[n], seg_x[n], seg_y[n] = _project(
            points, arc, 0, len(points), boxes, scale, xy[n, 0], xy[n, 1]
        )
    return s, lateral, seg_x, seg_y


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
def project_near(
    points: np.ndarray,
    arc: np.ndarray,
    offsets: np.ndarray,
    drivers: np.ndarray,
    positions: np.ndarray,
    others: np.ndarray,
    reach: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every agent within ``reach`` of each driver (but not at its place), projected onto that
    driver's path.

    Args:
        drivers: ``[K]`` the drivers' path indices; positions: ``[K, 2]`` where they are.
        others: ``[M, 4]`` everyone (x, y, v, θ).
    Returns: per pair, in driver then agent order: the pair's row in ``drivers`` and in
        ``others``, arc length s, signed lateral offset, and the closest segment's direction
        (dx, dy).
    """
    total = len(drivers) * len(others)
    row = np.empty(total, np.int64)
    agent = np.empty(total, np.int64)
    s_out = np.empty(total)
    lat_out = np.empty(total)
    seg_x = np.empty(total)
    seg_y = np.empty(total)
    n = 0
    for k in range(len(drivers)):
        d = drivers[k]
        lo, hi = offsets[d], offsets[d + 1]
        boxes, scale, boxed = np.empty((0, 4)), 0.0, False
        for j in range(len(others)):
            x, y = others[j, 0], others[j, 1]
            ex, ey = x - positions[k, 0], y - positions[k, 1]
            near = np.sqrt(ex * ex + ey * ey)
            if not (near > 1e-6 and near < reach):
                continue
            if not boxed:  # the driver's path boxes, once it has someone to project
                boxes, scale = _boxes(points, lo, hi)
                boxed = True
            s_out[n], lat_out[n], seg_x[n], seg_y[n] = _project(
                points, arc, lo, hi, boxes, scale, x, y
            )
            row[n], agent[n] = k, j
            n += 1
    return row[:n], agent[:n], s_out[:n], lat_out[:n], seg_x[:n], seg_y[:n]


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
    of :func:`project_near` (``sin_rel``/``cos_rel``: of the agent's heading relative to the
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
