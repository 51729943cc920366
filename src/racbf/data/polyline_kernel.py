"""Compiled projection onto a polyline (:meth:`racbf.data.route.Route.project` and the route
kernels of :mod:`racbf.agents.route_kernel` and :mod:`racbf.sim.path_kernel`).

The arithmetic of :meth:`racbf.data.route.Route.project` point by point (the same operations in
the same order, so the same float64 results; its first closest segment on a tie). A projection
skips the runs of :data:`BLOCK` segments that cannot hold the closest one (their bounding box
is further away). :func:`interp` is ``np.interp`` of one point, by numpy's formula.
"""

from __future__ import annotations

import numba
import numpy as np

#: segments per bounding box of :func:`segment_boxes`
BLOCK = 16


@numba.njit(cache=True)
def segment_boxes(points: np.ndarray, lo: int, hi: int) -> tuple[np.ndarray, float]:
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
def segment_distance(points: np.ndarray, p: int, x: float, y: float) -> tuple[float, float]:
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
def box_distance(boxes: np.ndarray, k: int, x: float, y: float) -> float:
    """Squared distance from (x, y) to box k (0 inside): no point of its segments is nearer."""
    dx = max(boxes[k, 0] - x, x - boxes[k, 2], 0.0)
    dy = max(boxes[k, 1] - y, y - boxes[k, 3], 0.0)
    return dx * dx + dy * dy


@numba.njit(cache=True)
def project_one(
    points: np.ndarray,
    arc: np.ndarray,
    lo: int,
    hi: int,
    boxes: np.ndarray,
    scale: float,
    x: float,
    y: float,
) -> tuple[float, float, float, float]:
    """(x, y) projected onto the polyline ``points[lo:hi]`` (its :func:`segment_boxes`): arc length
    s, signed lateral offset (left positive) and the closest segment's direction (dx, dy);
    its first closest segment on a tie.

    The segments are scanned in order, as one by one, but a run whose box is further than
    the nearest segment of the nearest box (by a margin far above the rounding of either
    distance) is skipped: none of its segments can be the first closest one.
    """
    near, near_box = np.inf, -1
    for k in range(len(boxes)):
        bound = box_distance(boxes, k, x, y)
        if bound < near:
            near, near_box = bound, k
    reach = np.inf
    if near_box >= 0:
        upper = np.inf
        for p in range(lo + near_box * BLOCK, min(lo + (near_box + 1) * BLOCK, hi - 1)):
            upper = min(upper, segment_distance(points, p, x, y)[0])
        margin = 1e-9 * (1.0 + scale + abs(x) + abs(y))
        reach = (np.sqrt(upper) + margin) ** 2
    best, best_dist, best_t = -1, 0.0, 0.0
    for k in range(len(boxes)):
        if box_distance(boxes, k, x, y) > reach:
            continue
        for p in range(lo + k * BLOCK, min(lo + (k + 1) * BLOCK, hi - 1)):
            dist, t = segment_distance(points, p, x, y)
            if best < 0 or dist < best_dist:
                best, best_dist, best_t = p, dist, t
    return on_segment(points, arc, best, best_dist, best_t, x, y)


@numba.njit(cache=True)
def on_segment(
    points: np.ndarray,
    arc: np.ndarray,
    best: int,
    best_dist: float,
    best_t: float,
    x: float,
    y: float,
) -> tuple[float, float, float, float]:
    """The projection of (x, y) on its closest segment ``best`` (squared distance
    ``best_dist``, fraction ``best_t`` along it): arc length s, signed lateral offset (left
    positive) and the segment's direction (dx, dy)."""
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
    boxes, scale = segment_boxes(points, 0, len(points))
    for n in range(count):
        s[n], lateral[n], seg_x[n], seg_y[n] = project_one(
            points, arc, 0, len(points), boxes, scale, xy[n, 0], xy[n, 1]
        )
    return s, lateral, seg_x, seg_y


@numba.njit(cache=True)
def interp(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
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
