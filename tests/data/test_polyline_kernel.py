"""The compiled polyline projection (:mod:`racbf.data.polyline_kernel`, what
:meth:`racbf.data.route.Route.project` runs) against the dense numpy projection."""

from __future__ import annotations

import numpy as np

from racbf.data import polyline_kernel
from racbf.data.route import Route, project_dense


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
        s, lateral, dx, dy = polyline_kernel.project_points(pts, route.arc_length, xy)
        want_s, want_lateral, want_heading = project_dense(pts, route.arc_length, xy)
        assert all(
            np.array_equal(a, b)
            for a, b in zip(route.project(xy), (want_s, want_lateral, want_heading), strict=True)
        )
        np.testing.assert_array_equal(s, want_s)
        np.testing.assert_array_equal(lateral, want_lateral)
        np.testing.assert_array_equal(np.arctan2(dy, dx), want_heading)


def test_projection_of_a_non_finite_point_is_the_first_segment_as_one_by_one():
    pts = np.column_stack((np.arange(100.0), np.zeros(100)))
    s, lateral, dx, dy = polyline_kernel.project_points(
        pts, Route(pts, np.ones(100)).arc_length, np.array([[np.nan, 0.0], [np.inf, 1.0]])
    )
    assert (dx[0], dy[0]) == (1.0, 0.0) and np.isnan(s[0])
    assert np.isnan(lateral[0])
