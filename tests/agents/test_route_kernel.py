"""The compiled route projection (:mod:`racbf.agents.route_kernel`) against Route.project."""

from __future__ import annotations

import numpy as np

from racbf.agents import route_kernel
from racbf.data.route import Route


def _routes(rng: np.random.Generator):
    """Long winding routes (many runs of segments), far from the origin (UTM-like), one that
    loops back over itself, one that retraces itself (equal segments: ties), short ones."""
    for offset in (0.0, 4.0e5, 5.0e6):
        for count in (2, 3, 17, 33, 400, 1500):
            heading = np.cumsum(rng.normal(0.0, 0.2, count))
            step = rng.uniform(0.2, 6.0, count)[:, None]
            pts = offset + np.cumsum(step * np.column_stack((np.cos(heading), np.sin(heading))), 0)
            yield pts
    t = np.linspace(0.0, 4 * np.pi, 300)
    yield np.column_stack((30 * np.cos(t) + 0.01 * t, 30 * np.sin(t)))  # circles twice
    forth = np.column_stack((np.arange(40.0), np.zeros(40)))
    yield np.vstack((forth, forth[-2::-1] + [0.0, 0.0]))  # back along the same line


def test_projection_is_route_projection_bit_for_bit():
    rng = np.random.default_rng(8)
    for pts in _routes(rng):
        route = Route(pts, np.ones(len(pts)))
        lo, hi = pts.min(0) - 20.0, pts.max(0) + 20.0
        xy = np.vstack(
            (
                rng.uniform(lo, hi, (200, 2)),
                pts[rng.integers(0, len(pts), 50)],  # on a vertex: two segments tie
                pts[rng.integers(0, len(pts), 50)] + rng.normal(0.0, 0.5, (50, 2)),
            )
        )
        s, lateral, dx, dy = route_kernel.project_points(pts, route.arc_length, xy)
        want_s, want_lateral, want_heading = route.project(xy)
        np.testing.assert_array_equal(s, want_s)
        np.testing.assert_array_equal(lateral, want_lateral)
        np.testing.assert_array_equal(np.arctan2(dy, dx), want_heading)


def test_projection_of_a_non_finite_point_is_the_first_segment_as_one_by_one():
    pts = np.column_stack((np.arange(100.0), np.zeros(100)))
    s, lateral, dx, dy = route_kernel.project_points(
        pts, Route(pts, np.ones(100)).arc_length, np.array([[np.nan, 0.0], [np.inf, 1.0]])
    )
    assert (dx[0], dy[0]) == (1.0, 0.0) and np.isnan(s[0])
    assert np.isnan(lateral[0])


def test_projection_near_each_driver_is_route_projection_bit_for_bit():
    rng = np.random.default_rng(9)
    paths = [pts for pts in _routes(rng) if len(pts) < 1000]
    points = np.concatenate(paths)
    offsets = np.cumsum([0] + [len(p) for p in paths]).astype(np.int64)
    arc = np.concatenate([Route(p, np.ones(len(p))).arc_length for p in paths])
    drivers = rng.integers(0, len(paths), 12).astype(np.int64)
    positions = np.array([paths[d][rng.integers(0, len(paths[d]))] for d in drivers])
    others = np.column_stack(
        (
            np.concatenate(paths)[rng.integers(0, len(points), 300)]
            + rng.normal(0.0, 30.0, (300, 2)),
            np.zeros((300, 2)),
        )
    )
    row, agent, s, lateral, dx, dy = route_kernel.project_near(
        points, arc, offsets, drivers, positions, others, 60.0
    )
    assert len(row) > 50
    for k in range(len(drivers)):
        route = Route(paths[drivers[k]], np.ones(len(paths[drivers[k]])))
        offset = others[:, :2] - positions[k]
        near = np.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1])
        want = np.flatnonzero((near > 1e-6) & (near < 60.0))
        mine = row == k
        np.testing.assert_array_equal(agent[mine], want)
        want_s, want_lateral, want_heading = route.project(others[want, :2])
        np.testing.assert_array_equal(s[mine], want_s)
        np.testing.assert_array_equal(lateral[mine], want_lateral)
        np.testing.assert_array_equal(np.arctan2(dy[mine], dx[mine]), want_heading)
