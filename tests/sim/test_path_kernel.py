"""The pruned path projection against the dense numpy projection (bit for bit) and shapely."""

from __future__ import annotations

import numpy as np
import shapely

from racbf.data.route import Route, project_dense
from racbf.geometry import arctan2
from racbf.sim import path_kernel
from tests.data.test_polyline_kernel import _routes


def _paths(rng: np.random.Generator) -> list[np.ndarray]:
    """Wiggly paths, one doubling back on itself (equal distances: ties), one with repeated
    points, one of two points."""
    paths = []
    for _ in range(5):
        turn = np.cumsum(rng.normal(0.0, 0.15, 240))
        steps = np.column_stack((np.cos(turn), np.sin(turn)))
        paths.append(rng.uniform(-50, 50, 2) + np.cumsum(steps, axis=0))
    line = np.column_stack((np.arange(60.0), np.zeros(60)))
    paths.append(np.concatenate((line, line[::-1][1:] + [0.0, 0.0])))
    paths.append(np.repeat(paths[0][:40], 2, axis=0))
    paths.append(np.array([[0.0, 0.0], [30.0, 10.0]]))
    return paths


def test_pruned_projection_is_the_full_scan_bit_for_bit():
    rng = np.random.default_rng(4)
    paths = _paths(rng)
    points = np.concatenate(paths)
    arc = np.concatenate(
        [
            np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            for p in paths
        ]
    )
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in paths])]).astype(np.int64)
    boxes, box_offsets = path_kernel.chunk_boxes(points, offsets)
    others = np.column_stack((rng.uniform(-120, 120, (400, 2)), rng.normal(size=(400, 2))))
    others[:40, :2] = points[rng.integers(0, len(points), 40)]  # on a path's points
    others[40:60, :2] = np.column_stack((rng.uniform(0, 59, 20), rng.normal(0, 2, 20)))
    drivers = np.arange(len(paths), dtype=np.int64)
    positions = rng.uniform(-60, 60, (len(paths), 2))
    args = (drivers, positions, others, 150.0)
    got = path_kernel.project_near(points, arc, offsets, boxes, box_offsets, *args)
    assert len(got[0]) > 1500
    for k in range(len(paths)):  # each driver's pairs: every agent near it, densely projected
        mine = got[0] == k
        offset = others[:, :2] - positions[k]
        near = np.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1])
        want = np.flatnonzero((near > 1e-6) & (near < 150.0))
        assert got[1][mine].tobytes() == want.tobytes()
        lo, hi = offsets[k], offsets[k + 1]
        s, lateral, heading = project_dense(points[lo:hi], arc[lo:hi], others[want, :2])
        assert got[2][mine].tobytes() == s.tobytes()
        assert got[3][mine].tobytes() == lateral.tobytes()
        assert arctan2(got[5][mine], got[4][mine]).tobytes() == heading.tobytes()
    # and s, |lateral| as shapely projects (off the doubled-back and repeated paths)
    row, agent, s, lateral = got[:4]
    for d in (0, 1, 2, 3, 4, 7):
        line = shapely.LineString(paths[d])
        pick = np.flatnonzero(row == d)
        xy = shapely.points(others[agent[pick], :2])
        np.testing.assert_allclose(s[pick], shapely.line_locate_point(line, xy), atol=1e-6)
        np.testing.assert_allclose(np.abs(lateral[pick]), shapely.distance(line, xy), atol=1e-9)


def test_chunk_boxes_hold_their_segments():
    rng = np.random.default_rng(1)
    paths = _paths(rng)
    points = np.concatenate(paths)
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in paths])]).astype(np.int64)
    boxes, box_offsets = path_kernel.chunk_boxes(points, offsets)
    for d, path in enumerate(paths):
        own = boxes[box_offsets[d] : box_offsets[d + 1]]
        assert len(own) == -(-(len(path) - 1) // path_kernel.CHUNK)
        for b, box in enumerate(own):
            run = path[b * path_kernel.CHUNK : (b + 1) * path_kernel.CHUNK + 1]
            np.testing.assert_array_equal(box, [*run.min(axis=0), *run.max(axis=0)])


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
    boxes, box_offsets = path_kernel.chunk_boxes(points, offsets)
    row, agent, s, lateral, dx, dy = path_kernel.project_near(
        points, arc, offsets, boxes, box_offsets, drivers, positions, others, 60.0
    )
    assert len(row) > 50
    for k in range(len(drivers)):
        route = Route(paths[drivers[k]], np.ones(len(paths[drivers[k]])))
        offset = others[:, :2] - positions[k]
        near = np.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1])
        want = np.flatnonzero((near > 1e-6) & (near < 60.0))
        mine = row == k
        np.testing.assert_array_equal(agent[mine], want)
        want_s, want_lateral, want_heading = project_dense(
            route.points, route.arc_length, others[want, :2]
        )
        np.testing.assert_array_equal(s[mine], want_s)
        np.testing.assert_array_equal(lateral[mine], want_lateral)
        np.testing.assert_array_equal(np.arctan2(dy[mine], dx[mine]), want_heading)


def test_leader_pairs_give_the_leaders_of_every_pair_bit_for_bit():
    """project_leaders keeps project_near's numbers for the pairs it keeps, and nearest_leaders
    finds the same leader, gap and speed from them as from every pair; it drops most pairs."""
    from racbf.agents import route_kernel

    rng = np.random.default_rng(11)
    paths = _paths(rng)
    points = np.concatenate(paths)
    arc = np.concatenate(
        [
            np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            for p in paths
        ]
    )
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in paths])]).astype(np.int64)
    boxes, box_offsets = path_kernel.chunk_boxes(points, offsets)
    count = 600
    others = np.column_stack(
        (rng.uniform(-120, 120, (count, 2)), rng.uniform(0, 20, count), rng.normal(0, 2, count))
    )
    on_path = rng.integers(0, len(points), 300)  # many agents near the paths
    others[:300, :2] = points[on_path] + rng.normal(0.0, 2.5, (300, 2))
    extents = np.column_stack((rng.uniform(0.5, 12.0, count), rng.uniform(0.5, 3.0, count)))
    leaders = 0
    for trial in range(6):
        drivers = rng.integers(0, len(paths), 40).astype(np.int64)
        s_driver = np.array([rng.uniform(0.0, arc[offsets[d + 1] - 1] + 5.0) for d in drivers])
        positions = np.array(
            [
                [
                    np.interp(
                        s, arc[offsets[d] : offsets[d + 1]], points[offsets[d] : offsets[d + 1], c]
                    )
                    for c in (0, 1)
                ]
                for d, s in zip(drivers, s_driver, strict=True)
            ]
        )
        driver_extents = np.column_stack((rng.uniform(3, 12, 40), rng.uniform(1.5, 3.0, 40)))
        margin, leader_range = 0.3 + 0.2 * trial, 40.0 + 10.0 * trial
        common = (points, arc, offsets, boxes, box_offsets, drivers, positions, others, 90.0)
        full = path_kernel.project_near(*common)
        kept = path_kernel.project_leaders(
            *common,
            s_driver,
            0.5 * driver_extents[:, 1] + margin,
            0.5 * np.hypot(extents[:, 0], extents[:, 1]),
            leader_range,
        )
        assert 0 < len(kept[0]) < len(full[0]) / 2
        where = {(int(k), int(j)): p for p, (k, j) in enumerate(zip(full[0], full[1], strict=True))}
        at = np.array([where[(int(k), int(j))] for k, j in zip(kept[0], kept[1], strict=True)])
        assert np.all(np.diff(at) > 0)  # the same order
        for a, b in zip(kept, full, strict=True):
            assert a.tobytes() == b[at].tobytes()
        found = []
        for row, agent, s, lateral, sx, sy in (full, kept):
            rel = others[agent, 3] - arctan2(sy, sx)
            found.append(
                route_kernel.nearest_leaders(
                    len(drivers),
                    row,
                    agent,
                    s,
                    lateral,
                    np.sin(rel),
                    np.cos(rel),
                    s_driver,
                    driver_extents,
                    others,
                    extents,
                    leader_range,
                    margin,
                )
            )
        for a, b in zip(*found, strict=True):
            assert a.tobytes() == b.tobytes()
        leaders += int(found[0][0].sum())
    assert leaders > 50
