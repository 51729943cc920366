"""Road-boundary CBF rows: geometry, derivatives, and a closed loop that stays on the road."""

import numpy as np
import shapely
import torch

from racbf.control import FilterConfig, SafetyFilter
from racbf.control.road import RoadConfig, boundary_segments, road_rows
from racbf.data.scene import SceneMap
from racbf.dynamics import step

F64 = torch.float64
ROAD = np.array([[-50.0, 0.0], [400.0, 0.0], [400.0, 8.0], [-50.0, 8.0]])
EXTENT = np.array([4.5, 1.9])


def test_boundary_segments_keep_the_road_on_their_left():
    # two overlapping polygons given clockwise: the union's outline, re-oriented
    scene_map = SceneMap(drivable_areas=[ROAD[::-1], np.array([[0, 0], [0, -5], [9, -5], [9, 0]])])
    seg = boundary_segments(scene_map)
    area = shapely.union_all([shapely.Polygon(p) for p in scene_map.drivable_areas])
    assert np.isclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1).sum(), area.length)
    mid = seg.mean(1)
    tangent = seg[:, 1] - seg[:, 0]
    left = mid + 1e-3 * np.stack((-tangent[:, 1], tangent[:, 0]), -1) / np.linalg.norm(
        tangent, axis=-1, keepdims=True
    )
    assert all(area.contains(shapely.Point(p)) for p in left)
    assert boundary_segments(None).shape == (0, 2, 2)


def corner_room(state, corner, tau, d_min=0.1):
    """Room of a box corner over the lower edge y = 0 after τ s of straight flow (by hand)."""
    _, y, v, th = state
    sx, sy = corner
    cy = (
        y
        + v * tau * np.sin(th)
        + sx * 0.5 * EXTENT[0] * np.sin(th)
        + sy * 0.5 * EXTENT[1] * np.cos(th)
    )
    return cy - d_min


def test_rows_match_finite_differences_of_the_corner_room():
    state = np.array([3.0, 1.6, 12.0, -0.08])
    rows = road_rows(state[None], EXTENT[None], boundary_segments(SceneMap([ROAD])), 0.5, 1.0)
    # the lower edge is the first segment; its least branch is the front-right corner at τ = T
    room = rows.room[0].numpy()
    best = int(np.argmin(room))
    expected = corner_room(state, (1, -1), 1.0)
    assert np.isclose(room[best], expected)
    eps = 1e-6
    d_v = (corner_room(state + [0, 0, eps, 0], (1, -1), 1.0) - expected) / eps
    d_th = (corner_room(state + [0, 0, 0, eps], (1, -1), 1.0) - expected) / eps
    np.testing.assert_allclose(rows.lg[0, best].numpy(), [d_v, d_th], rtol=1e-4)
    lf = state[2] * np.sin(state[3])  # d/dt of the room under the drift: v sin θ
    assert np.isclose(rows.offset[0, best], lf + 0.5 * expected)


def drive(with_road, seconds=4.0, dt=0.1):
    """A car drifting at 0.1 rad toward the edge, desired input 0; True if it stayed on."""
    cfg = FilterConfig(cost="acceleration", road=RoadConfig(enabled=with_road))
    filt = SafetyFilter(cfg)
    seg = boundary_segments(SceneMap([ROAD]))
    road = shapely.Polygon(ROAD)
    x = torch.tensor([[0.0, 2.0, 20.0, -0.1]], dtype=F64)
    ext = torch.tensor(EXTENT[None], dtype=F64)
    inside = True
    for _ in range(round(seconds / dt)):
        rows = road_rows(x.numpy(), EXTENT[None], seg, cfg.alpha, 1.0, cfg.road)
        out = filt(
            x,
            ext,
            x[:, None],
            ext[:, None],
            torch.zeros(1, 1, dtype=torch.bool),
            torch.zeros(1, 2, dtype=F64),
            None,
            rows if with_road else None,
        )
        x = step(x, out.u, dt)
        px, py, _, th = x[0].tolist()
        box = shapely.affinity.rotate(
            shapely.box(px - 2.25, py - 0.95, px + 2.25, py + 0.95), th, use_radians=True
        )
        inside &= road.contains(box)
    return inside


def test_road_rows_keep_the_box_on_the_road_and_steer():
    assert drive(with_road=True)
    assert not drive(with_road=False)


def drive_to_road_end(speed, brake, seconds=12.0, dt=0.1):
    """A car at ``speed`` toward the road's end (an edge across its lane at x = 100) wanting
    +1 m/s²; returns the largest x its front reached and its last speed."""
    cfg = FilterConfig(cost="acceleration", road=RoadConfig(brake=brake))
    filt, ext = SafetyFilter(cfg), torch.tensor(EXTENT[None], dtype=F64)
    seg = boundary_segments(SceneMap([np.array([[-50.0, 0.0], [100, 0], [100, 8], [-50, 8]])]))
    x = torch.tensor([[0.0, 4.0, speed, 0.0]], dtype=F64)
    reach = -np.inf
    for _ in range(round(seconds / dt)):
        rows = road_rows(x.numpy(), EXTENT[None], seg, cfg.alpha, 1.0, cfg.road)
        nobody = torch.zeros(1, 1, dtype=torch.bool)
        u_des = torch.tensor([[1.0, 0.0]], dtype=F64)
        x = step(x, filt(x, ext, x[:, None], ext[:, None], nobody, u_des, None, rows).u, dt)
        reach = max(reach, float(x[0, 0]) + EXTENT[0] / 2)
    return reach, float(x[0, 2])


def test_braking_backup_stops_before_a_road_end_the_idle_backup_overruns():
    """The idle backup (h ≥ 0 = room for 1 s at constant speed) cannot stop within the box's
    9 m/s² at 30 m/s (30²/18 = 50 m > 30 m) and overruns the edge; the braking backup, which
    also looks as far ahead as it travels, stops before it (d̲ = 0.1 m) from 10 and 30 m/s."""
    for speed in (10.0, 30.0):
        front, last = drive_to_road_end(speed, brake=6.0)
        assert front < 100.0 - 0.1 + 1e-3 and abs(last) < 0.5
    front, _ = drive_to_road_end(30.0, brake=0.0)
    assert front > 100.0


def test_far_segments_change_no_row():
    """Dropping far edges before the branch work keeps exactly the rows of the near ones."""
    seg = boundary_segments(SceneMap([ROAD]))
    far = seg + np.array([0.0, 500.0])  # the same road 500 m away
    state = np.array([[3.0, 1.6, 12.0, -0.08], [30.0, 6.5, 8.0, 0.1]])
    ext = np.stack((EXTENT, EXTENT))
    near_only = road_rows(state, ext, seg, 0.5, 1.0)
    both = road_rows(state, ext, np.concatenate((far, seg)), 0.5, 1.0)
    assert bool(near_only.mask.any(-1).all())
    for a, b in zip(near_only, both, strict=True):
        torch.testing.assert_close(a, b)


def test_a_flow_passing_beside_a_short_edge_gets_no_row_from_its_line():
    """A short edge (a notch's side, 2.5 m long, tilted 15°) beside the path: the straight flow
    crosses its line beyond its end, not the edge, so no branch of it is used; the same edge
    moved onto the path, where the flow does cross it, is used."""
    state = np.array([[0.0, 0.0, 17.5, np.pi]])  # westward; the flow ends 17.5 m on, x = -17.5
    tilt = np.radians(15.0)
    down = np.array([np.sin(tilt), -np.cos(tilt)])  # the edge runs south, road to its east

    def rows_of(top):
        edge = np.array([[top, top + 2.5 * down]])
        return road_rows(state, EXTENT[None], edge, 0.5, 1.0, RoadConfig(radius=20.0))

    beside = rows_of(np.array([-10.0, 6.0]))  # tip 3.6 m north of the path
    flow = shapely.LineString([(0.0, 0.0), (-17.5, 0.0)]).buffer(EXTENT[1] / 2)
    assert not flow.intersects(shapely.LineString([(-10.0, 6.0), tuple([-10.0, 6.0] + 2.5 * down)]))
    assert not bool(beside.mask.any())
    across = rows_of(np.array([-10.0, 1.2]))  # now the edge crosses the corners' paths
    assert bool(across.mask.any()) and float(across.room[across.mask].min()) < 0
