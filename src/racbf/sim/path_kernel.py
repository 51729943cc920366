"""Compiled projection of the agents near each log-replay driver onto its path, pruned by boxes.

:func:`project_near` returns, for every agent near a driver, the same float64 numbers as
:meth:`racbf.data.route.Route.project` onto the driver's path (the closest segment by the same
arithmetic, :func:`racbf.data.polyline_kernel.segment_distance`; the first one on a tie), but looks at a run of :data:`CHUNK` segments of a path only where the
run's bounding box (:func:`chunk_boxes`) is not further from the point than the closest
segment found so far by more than :data:`MARGIN_M` (far above rounding): a driver's path is a
few hundred 1 m segments, of which the few near the point decide.

:func:`project_leaders` returns the subset of those pairs in which the agent can be the
driver's leader (:func:`racbf.agents.route_kernel.nearest_leaders`: ahead along the path,
within the leader range, inside the corridor), the same numbers for each pair kept: a pair is
dropped, unprojected, when every box that could hold the agent's closest segment is further
than the corridor reaches (with any heading of the agent) or spans arc lengths that are not
ahead within range.
"""

from __future__ import annotations

import numba
import numpy as np

from racbf.data.polyline_kernel import box_distance, on_segment, segment_distance

CHUNK = 8  # segments per bounding box
MARGIN_M = 1e-6  # a box this much further than the closest segment so far is skipped, m


@numba.njit(cache=True)
def chunk_boxes(points: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding boxes of each path's runs of :data:`CHUNK` segments.

    Args: points ``[P, 2]`` and offsets ``[D + 1]`` of the packed paths (each of at least two
        points).
    Returns: boxes ``[Q, 4]`` (x min, y min, x max, y max) and box offsets ``[D + 1]``: path
        ``d``'s box ``b`` covers segments ``b·CHUNK`` to ``(b + 1)·CHUNK − 1`` (the last run
        shorter), their end points included.
    """
    count = len(offsets) - 1
    box_offsets = np.zeros(count + 1, np.int64)
    for d in range(count):
        segments = offsets[d + 1] - offsets[d] - 1
        box_offsets[d + 1] = box_offsets[d] + (segments + CHUNK - 1) // CHUNK
    boxes = np.empty((box_offsets[count], 4))
    for d in range(count):
        lo, hi = offsets[d], offsets[d + 1]
        for b in range(box_offsets[d], box_offsets[d + 1]):
            first = lo + (b - box_offsets[d]) * CHUNK
            last = min(first + CHUNK, hi - 1)
            x0, y0 = points[first, 0], points[first, 1]
            x1, y1 = x0, y0
            for p in range(first + 1, last + 1):
                x0, x1 = min(x0, points[p, 0]), max(x1, points[p, 0])
                y0, y1 = min(y0, points[p, 1]), max(y1, points[p, 1])
            boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3] = x0, y0, x1, y1
    return boxes, box_offsets


@numba.njit(cache=True)
def _box_gap(boxes: np.ndarray, b: int, x: float, y: float) -> float:
    """Distance of (x, y) to box b (0 inside)."""
    dx = max(boxes[b, 0] - x, x - boxes[b, 2], 0.0)
    dy = max(boxes[b, 1] - y, y - boxes[b, 3], 0.0)
    return np.sqrt(dx * dx + dy * dy)


@numba.njit(cache=True)
def _project(
    points: np.ndarray,
    arc: np.ndarray,
    lo: int,
    hi: int,
    boxes: np.ndarray,
    box_lo: int,
    box_hi: int,
    x: float,
    y: float,
    gaps: np.ndarray,
) -> tuple[float, float, float, float]:
    """(x, y) projected onto the polyline ``points[lo:hi]``: arc length s, signed lateral
    offset (left positive) and the closest segment's direction (dx, dy); its first closest
    segment on a tie. The first segment, then the nearest box's, then the other boxes' (``gaps``:
    room for the squared distances to the boxes)."""
    best_dist, best_t = segment_distance(points, lo, x, y)
    best = lo
    nearest, nearest_gap = box_lo, np.inf
    for b in range(box_lo, box_hi):
        gaps[b - box_lo] = box_distance(boxes, b, x, y)  # squared: no root per box
        if gaps[b - box_lo] < nearest_gap:
            nearest, nearest_gap = b, gaps[b - box_lo]
    for k in range(box_lo - 1, box_hi):
        b = nearest if k < box_lo else k
        if k >= box_lo and (
            b == nearest or gaps[b - box_lo] > (np.sqrt(best_dist) + MARGIN_M) ** 2
        ):
            continue
        first = lo + (b - box_lo) * CHUNK
        for p in range(first, min(first + CHUNK, hi - 1)):
            dist, t = segment_distance(points, p, x, y)
            if dist < best_dist or (dist == best_dist and p < best):
                best, best_dist, best_t = p, dist, t
    return on_segment(points, arc, best, best_dist, best_t, x, y)


#: slack of the leader tests of :func:`project_leaders`, m (far above rounding, far below a car)
LEADER_SLACK_M = 1e-3


@numba.njit(cache=True)
def project_leaders(
    points: np.ndarray,
    arc: np.ndarray,
    offsets: np.ndarray,
    boxes: np.ndarray,
    box_offsets: np.ndarray,
    drivers: np.ndarray,
    positions: np.ndarray,
    others: np.ndarray,
    reach: float,
    s_driver: np.ndarray,
    corridor: np.ndarray,
    across: np.ndarray,
    leader_range: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pairs of :func:`project_near` in which the agent can be the driver's leader, in the
    same order and with the same numbers (:func:`project_near` is this function with every
    pair a possible leader).

    Args (besides :func:`project_near`'s):
        s_driver: ``[K]`` the drivers' arc lengths, m.
        corridor: ``[K]`` half the corridor's width without the agent: half the driver's
            width plus the corridor margin, m.
        across: ``[M]`` the most an agent reaches across a corridor at any heading (half its
            diagonal), m.
        leader_range: an agent further ahead along the path is not a leader, m.
    A pair is dropped when every box of the path within ``corridor[k] + across[j]`` of the
    agent (the only boxes that can hold a closest segment at |lateral| inside the corridor)
    ends at an arc length ≤ ``s_driver[k]`` or starts ≥ ``s_driver[k] + leader_range``, or
    when there is no such box (each test with :data:`LEADER_SLACK_M` to spare).
    """
    total = len(drivers) * len(others)
    row = np.empty(total, np.int64)
    agent = np.empty(total, np.int64)
    s_out = np.empty(total)
    lat_out = np.empty(total)
    seg_x = np.empty(total)
    seg_y = np.empty(total)
    n = 0
    gaps = np.empty(max(np.max(np.diff(box_offsets)), 1) if len(box_offsets) > 1 else 1)
    for k in range(len(drivers)):
        d = drivers[k]
        lo, hi = offsets[d], offsets[d + 1]
        box_lo, box_hi = box_offsets[d], box_offsets[d + 1]
        behind = s_driver[k] - LEADER_SLACK_M
        beyond = s_driver[k] + leader_range + LEADER_SLACK_M
        # the boxes whose arc lengths reach into (behind, beyond): a run, the boxes in arc order
        ahead_lo, ahead_hi = box_hi, box_lo
        for b in range(box_lo, box_hi):
            first = lo + (b - box_lo) * CHUNK
            if arc[min(first + CHUNK, hi - 1)] > behind and arc[first] < beyond:
                ahead_lo, ahead_hi = min(ahead_lo, b), b + 1
        for j in range(len(others)):
            x, y = others[j, 0], others[j, 1]
            ex, ey = x - positions[k, 0], y - positions[k, 1]
            near = np.sqrt(ex * ex + ey * ey)
            if not (near > 1e-6 and near < reach):
                continue
            bound = corridor[k] + across[j] + LEADER_SLACK_M
            candidate = False
            for b in range(ahead_lo, ahead_hi):
                if _box_gap(boxes, b, x, y) < bound:
                    candidate = True
                    break
            if not candidate:
                continue
            s_out[n], lat_out[n], seg_x[n], seg_y[n] = _project(
                points, arc, lo, hi, boxes, box_lo, box_hi, x, y, gaps
            )
            row[n], agent[n] = k, j
            n += 1
    return row[:n], agent[:n], s_out[:n], lat_out[:n], seg_x[:n], seg_y[:n]


@numba.njit(cache=True)
def project_near(
    points: np.ndarray,
    arc: np.ndarray,
    offsets: np.ndarray,
    boxes: np.ndarray,
    box_offsets: np.ndarray,
    drivers: np.ndarray,
    positions: np.ndarray,
    others: np.ndarray,
    reach: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every agent within ``reach`` of each driver (but not at its place), projected onto that
    driver's path, with the paths' boxes
    (:func:`chunk_boxes`).

    Args:
        drivers: ``[K]`` the drivers' path indices; positions: ``[K, 2]`` where they are.
        others: ``[M, 4]`` everyone (x, y, v, θ).
    Returns: per pair, in driver then agent order: the pair's row in ``drivers`` and in
        ``others``, arc length s, signed lateral offset, and the closest segment's direction
        (dx, dy).
    """
    count, inf = len(drivers), np.inf
    return project_leaders(
        points,
        arc,
        offsets,
        boxes,
        box_offsets,
        drivers,
        positions,
        others,
        reach,
        np.zeros(count),  # arc lengths are ≥ 0: every box is ahead within an infinite range
        np.full(count, inf),
        np.full(len(others), inf),
        inf,
    )
