"""Road-boundary CBF rows: geometry, derivatives, and a closed loop that stays on the road."""

import numpy as np
import pytest
import shapely
import torch

from racbf.control import FilterConfig, SafetyFilter
from racbf.control.road import (
    RoadConfig,
    boundary_segments,
    road_rows,
    route_curvature,
    segment_joints,
)
from racbf.data.route import Route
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
    room = rows.room[0]
    best = int(np.argmin(room))
    expected = corner_room(state, (1, -1), 1.0)
    assert np.isclose(room[best], expected)
    eps = 1e-6
    d_v = (corner_room(state + [0, 0, eps, 0], (1, -1), 1.0) - expected) / eps
    d_th = (corner_room(state + [0, 0, 0, eps], (1, -1), 1.0) - expected) / eps
    np.testing.assert_allclose(rows.lg[0, best], [d_v, d_th], rtol=1e-4)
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
    # nothing near, one or two candidate arcs: no rows
    for kappa in (np.zeros(2), np.zeros((2, 2))):
        assert road_rows(state, ext, far, 0.5, 1.0, RoadConfig(), kappa).mask.shape == (2, 0)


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


def integrated_corner_room(state, corner, tau, kappa, d_min=0.1, steps=20000):
    """Room over the lower edge y = 0 of a box corner after τ s of the arc backup (a = 0,
    ω = κv), integrated numerically with small Euler steps (independent of the closed form)."""
    x, y, v, th = state
    h = tau / steps
    for _ in range(steps):
        x, y, th = x + h * v * np.cos(th), y + h * v * np.sin(th), th + h * kappa * v
    sx, sy = corner
    cy = y + sx * 0.5 * EXTENT[0] * np.sin(th) + sy * 0.5 * EXTENT[1] * np.cos(th)
    return cy - d_min


def test_arc_rows_match_an_integrated_flow_and_its_finite_differences():
    """With κ ≠ 0 every branch's room, ∂/∂v and ∂/∂θ match the numerically integrated
    turning flow (κ held fixed), and the offset is L_f d + α d with L_f d = v sin θ."""
    state = np.array([3.0, 1.6, 12.0, -0.08])
    kappa = -0.04  # turning right, toward the lower edge
    cfg = RoadConfig(active=100.0, span=100.0, radius=6.0, samples=3)  # every branch, one edge
    rows = road_rows(
        state[None], EXTENT[None], boundary_segments(SceneMap([ROAD])), 0.5, 1.0, cfg, [kappa]
    )
    assert rows.mask.shape[1] == 12 and bool(rows.mask.all())  # 4 corners × 3 samples
    signs = [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    eps = 1e-5
    for k, corner in enumerate(signs):
        for f, tau in enumerate((0.0, 0.5, 1.0)):
            b = 3 * k + f  # corner-major
            room = integrated_corner_room(state, corner, tau, kappa)
            assert abs(float(rows.room[0, b]) - room) < 1e-3
            if tau == 0.0:
                continue
            d_v = (integrated_corner_room(state + [0, 0, eps, 0], corner, tau, kappa) - room) / eps
            d_th = (integrated_corner_room(state + [0, 0, 0, eps], corner, tau, kappa) - room) / eps
            np.testing.assert_allclose(rows.lg[0, b], [d_v, d_th], rtol=2e-3, atol=2e-3)
            lf = state[2] * np.sin(state[3])
            assert np.isclose(float(rows.offset[0, b]), lf + 0.5 * float(rows.room[0, b]))


def curved_lane(inner=46.8, width=3.2):
    """A 180° sector of a ring road (one lane), its centre line as a CCW route."""
    outer, centre = inner + width, inner + width / 2
    a = np.radians(np.linspace(-20.0, 160.0, 721))
    arc = np.stack((np.cos(a), np.sin(a)), -1)
    poly = np.concatenate((outer * arc, inner * arc[::-1]))
    return poly, Route(centre * arc, np.full(len(a), 30.0)), centre


def drive_curve(config, speed=17.0, seconds=4.0, dt=0.1):
    """A car on the lane's centre line at ``speed``, its desired input keeping the lane at
    constant speed; returns whether its box stayed on the road and its last speed."""
    poly, route, centre = curved_lane()
    cfg = FilterConfig(cost="acceleration", road=config)
    filt, ext = SafetyFilter(cfg), torch.tensor(EXTENT[None], dtype=F64)
    seg, road = boundary_segments(SceneMap([poly])), shapely.Polygon(poly)
    x = torch.tensor([[centre, 0.0, speed, np.pi / 2]], dtype=F64)
    inside = True
    for _ in range(round(seconds / dt)):
        state = x.numpy()
        kappa = route_curvature(route, state, 1.0, config)
        rows = road_rows(state, EXTENT[None], seg, config.alpha, 1.0, config, kappa)
        _, lateral, _ = route.project(state[:, :2])
        u_des = torch.tensor([[0.0, state[0, 2] / centre - 0.3 * lateral[0]]], dtype=F64)
        nobody = torch.zeros(1, 1, dtype=torch.bool)
        x = step(x, filt(x, ext, x[:, None], ext[:, None], nobody, u_des, None, rows).u, dt)
        px, py, _, th = x[0].tolist()
        box = shapely.affinity.rotate(
            shapely.box(px - 2.25, py - 0.95, px + 2.25, py + 0.95), th, use_radians=True
        )
        inside &= road.contains(box)
    return inside, float(x[0, 2])


def test_the_backup_arc_keeps_a_car_in_its_curved_lane_at_speed():
    """A 3.2 m lane on a 48 m curve at 17 m/s: the straight backup runs off the outside of the
    curve within T (17²/(2·48) = 3 m against 0.55 m of room), so the filter brakes until it no
    longer does (below √(2·48·0.55) = 7.3 m/s); the arc that follows the route keeps 17 m/s.
    With the pairwise α = 0.5 the chords' rise and fall (RoadConfig.alpha) slow the car with
    the arc below 10 m/s too."""
    inside, speed = drive_curve(RoadConfig())
    assert inside and speed > 16.5
    inside, speed = drive_curve(RoadConfig(follow_route=False))
    assert speed < 8.0
    inside, speed = drive_curve(RoadConfig(alpha=0.5))
    assert inside and speed < 10.0


def test_route_curvature_is_signed_and_averaged_over_the_flow():
    a = np.linspace(0.0, np.pi, 400)
    ccw = Route(20.0 * np.stack((np.cos(a), np.sin(a)), -1), np.full(400, 10.0))
    cw = Route(ccw.points[::-1].copy(), ccw.speed_limits)
    straight = Route(np.array([[0.0, 0.0], [100.0, 0.0]]), np.full(2, 10.0))
    on = np.array([[0.0, 20.0, 10.0, np.pi]])  # the top of the half circle, 10 m/s
    np.testing.assert_allclose(route_curvature(ccw, on, 1.0), [1 / 20.0], rtol=1e-2)
    np.testing.assert_allclose(route_curvature(cw, on, 1.0), [-1 / 20.0], rtol=1e-2)
    assert route_curvature(straight, np.array([[5.0, 1.0, 10.0, 0.0]]), 1.0)[0] == 0.0
    assert route_curvature(ccw, on, 1.0, RoadConfig(follow_route=False))[0] == 0.0


ISLAND = np.array([[0, 0], [40, 0], [40, 20], [22, 20], [20, 10], [18, 20], [0, 20.0]])


def test_segment_joints_tell_an_islands_tip_from_convex_corners():
    """A road with a wedge-shaped island (tip at (20, 10)): the boundary turns right, away
    from the road, only at the tip; every other corner turns left."""
    seg = boundary_segments(SceneMap([ISLAND]))
    joints = segment_joints(seg)
    assert (~joints).sum() == 2  # the tip: the end of one side, the start of the other
    tips = np.concatenate((seg[~joints[:, 1], 1], seg[~joints[:, 0], 0]))
    np.testing.assert_allclose(tips, [[20.0, 10.0], [20.0, 10.0]], atol=0.05)  # closing moves it


def test_a_flow_passing_below_an_islands_tip_gets_no_row_from_its_sides():
    """A car at 15 m/s passes 0.55 m below the island's tip: its swept box misses the island,
    and no row says otherwise; taking the tip as a convex corner (± span beyond it) would give
    a row from a side's line, which runs across the road below the tip, metres deep."""
    seg = boundary_segments(SceneMap([ISLAND]))
    state = np.array([[14.0, 8.5, 15.0, 0.0]])
    swept = shapely.LineString([(14.0 - 2.25, 8.5), (29.0 + 2.25, 8.5)]).buffer(0.95, cap_style=2)
    assert not swept.intersects(shapely.Polygon([[22, 20], [20, 10], [18, 20]]))
    cfg = RoadConfig(radius=20.0)
    rows = road_rows(state, EXTENT[None], seg, 2.0, 1.0, cfg, None, segment_joints(seg))
    assert float(rows.room[rows.mask].min()) > 0
    convex = road_rows(state, EXTENT[None], seg, 2.0, 1.0, cfg, None, np.ones((len(seg), 2), bool))
    assert float(convex.room[convex.mask].min()) < -5


def test_road_rows_take_the_backup_with_more_room_and_the_straight_one_off_road():
    """Candidate arcs [0, κ]: on the curved lane the route's arc has room where the straight
    flow has none, so its rows are taken; with the box already over the outer edge neither has
    room, and the straight one's rows are taken (it recovers by driving ahead)."""
    poly, route, centre = curved_lane()
    seg = boundary_segments(SceneMap([poly]))

    def rows_of(state, kappa):
        return road_rows(state, EXTENT[None], seg, 2.0, 1.0, RoadConfig(), kappa)

    def least(rows):
        return float(np.where(rows.mask, rows.room, np.inf).min())

    for radius, arc_wins in ((centre, True), (centre + 1.4, False)):
        state = np.array([[radius, 0.0, 17.0, np.pi / 2]])
        kappa = route_curvature(route, state, 1.0)
        straight, arc = rows_of(state, np.zeros(1)), rows_of(state, kappa)
        assert least(straight) < 0 and (least(arc) >= 0) == arc_wins
        both = rows_of(state, np.stack((np.zeros(1), kappa), -1))
        chosen = arc if arc_wins else straight
        width = chosen.mask.shape[1]  # the options are padded to the wider one, masked
        assert not bool(both.mask[:, width:].any())
        for a, b in zip(both, chosen, strict=True):
            np.testing.assert_array_equal(a[:, :width], b)


SPIKE = np.array(
    [[-50.0, 0.0], [100.5, 0.0], [101.0, 2.3], [101.5, 0.0], [400, 0], [400, 8], [-50, 8]]
)


def box_at(state, fraction, kappa=0.0, horizon=1.0):
    """The box after ``fraction``·vT of the arc backup, built with shapely (by hand)."""
    x, y, v, th = state
    sigma = fraction * v * horizon
    if kappa == 0.0:
        cx, cy, phi = x + sigma * np.cos(th), y + sigma * np.sin(th), th
    else:
        phi = th + kappa * sigma
        cx = x + (np.sin(phi) - np.sin(th)) / kappa
        cy = y - (np.cos(phi) - np.cos(th)) / kappa
    half_l, half_w = EXTENT / 2
    box = shapely.box(cx - half_l, cy - half_w, cx + half_l, cy + half_w)
    return shapely.affinity.rotate(box, phi, origin=(cx, cy), use_radians=True)


def signed_gap(box, point):
    """The point's distance to the box, negative inside (shapely)."""
    gap = box.exterior.distance(point)
    return -gap if box.contains(point) else gap


def test_a_spike_between_the_corners_is_caught_by_its_tip_row():
    """A spike of the road's edge (tip at (101, 2.3)) 0.25 m into the box's side, every corner
    on the road: the corner rows see nothing wrong, the tip's row alone has room −0.25 − d̲
    (the tip's depth in the box by shapely)."""
    seg = boundary_segments(SceneMap([SPIKE]))
    state = np.array([[101.0, 3.0, 0.0, 0.0]])  # box y from 2.05: the tip 0.25 m inside
    box, tip = box_at(state[0], 0.0), shapely.Point(101.0, 2.3)
    corners = shapely.MultiPoint(np.asarray(box.exterior.coords)[:-1])
    road = shapely.Polygon(SPIKE)
    assert road.contains(corners) and not road.contains(box)
    rows = road_rows(state, EXTENT[None], seg, 2.0, 1.0, RoadConfig(), None, segment_joints(seg))
    assert np.isclose(float(rows.room[rows.mask].min()), signed_gap(box, tip) - 0.1, atol=0.02)
    assert int((rows.room[rows.mask] < 0).sum()) == 1  # the tip's row alone: corners are on


def test_tip_rows_match_finite_differences_of_the_distance_to_the_box():
    """For a tip ahead and beside a turning flow, the tip row's room is the shapely distance
    from the tip to the box at the least sample, and its ∂/∂v, ∂/∂θ match finite differences
    of that distance at the same fraction of the flow."""
    from racbf.control import road_kernel

    state = np.array([8.0, 3.2, 12.0, 0.05])
    kappa = -0.02
    tip = np.array([[19.0, 1.2]])
    used, lg = np.zeros((1, 16), bool), np.zeros((1, 16, 2))
    offset, room = np.zeros((1, 16)), np.zeros((1, 16))
    road_kernel._tip_rows(
        0,
        state[None],
        EXTENT[None],
        kappa,
        tip,
        np.linspace(0.0, 1.0, 16),
        2.0,
        RoadConfig().d_min,
        RoadConfig().radius,
        state[None, 2],  # σ_e = v · 1 s
        np.ones(1),
        0,
        used,
        lg,
        offset,
        room,
    )
    (b,) = np.flatnonzero(used[0])
    fraction = b / 15
    point = shapely.Point(tip[0])

    def gap(s):
        return signed_gap(box_at(s, fraction, kappa), point) - 0.1

    fine = [signed_gap(box_at(state, f, kappa), point) - 0.1 for f in np.linspace(0, 1, 16)]
    assert np.isclose(room[0, b], gap(state), atol=1e-6) and np.isclose(room[0, b], min(fine))
    eps = 1e-6
    d_v = (gap(state + [0, 0, eps, 0]) - gap(state)) / eps
    d_th = (gap(state + [0, 0, 0, eps]) - gap(state)) / eps
    np.testing.assert_allclose(lg[0, b], [d_v, d_th], rtol=1e-3, atol=1e-4)
    d_x = (gap(state + [eps, 0, 0, 0]) - gap(state)) / eps
    d_y = (gap(state + [0, eps, 0, 0]) - gap(state)) / eps
    drift = state[2] * (d_x * np.cos(state[3]) + d_y * np.sin(state[3]))
    assert np.isclose(offset[0, b], drift + 2.0 * room[0, b], atol=1e-3)


def test_a_corner_inside_a_thin_wedge_is_as_deep_as_its_nearest_side():
    """The box's front-left corner 0.2 m inside the island's wedge (near its left side, 2.2 m
    from its right side), the tip outside the box: the rows' least room is the corner's depth
    by shapely (its distance to the road) less d̲, not the 2.2 m to the far side."""
    seg = boundary_segments(SceneMap([ISLAND]))
    state = np.array([[16.75, 15.05, 0.0, 0.0]])  # box x 14.5–19, y 14.1–16
    box = box_at(state[0], 0.0)
    corner = shapely.Point(19.0, 16.0)
    road = shapely.Polygon(ISLAND)
    assert not road.contains(corner) and not box.contains(shapely.Point(20.0, 10.0))
    depth = road.exterior.distance(corner)
    assert 0.15 < depth < 0.25
    rows = road_rows(state, EXTENT[None], seg, 2.0, 1.0, RoadConfig(), None, segment_joints(seg))
    assert np.isclose(float(rows.room[rows.mask].min()), -depth - 0.1, atol=0.03)


def test_a_centre_inside_an_island_gets_its_tip_rows_only():
    """A car inside a square island (off road, beyond every edge's line by more than half its
    width) keeps no segment row but the island's four corners (reflex tips, within the radius):
    their rows, not an error."""
    corners = np.array([[-5.0, -5.0], [-5.0, 5.0], [5.0, 5.0], [5.0, -5.0]])  # road outside
    segments = np.stack((corners, np.roll(corners, -1, 0)), 1)
    assert not segment_joints(segments)[:, 1].any()  # every corner an island's tip
    state = np.array([[0.0, 0.0, 5.0, 0.3]])
    rows = road_rows(state, EXTENT[None], segments, 0.5, 1.0, RoadConfig())
    assert int(rows.mask.sum()) == 4
    assert np.isfinite(rows.lg[rows.mask]).all() and np.isfinite(rows.offset[rows.mask]).all()


def test_segment_reach_matches_shapely_distances_and_the_side_of_each_line():
    """A segment is reached where the centre's distance to it (shapely) is within the radius
    (plus the braking backup's look-ahead) and the centre lies at most half the width beyond
    its line, for random centres around a star-shaped road with reflex vertices."""
    from racbf.control.road_kernel import reach

    rng = np.random.default_rng(3)
    angle = np.sort(rng.uniform(0.0, 2 * np.pi, 11))
    radius = rng.uniform(8.0, 30.0, 11)
    star = np.stack((radius * np.cos(angle), radius * np.sin(angle)), 1)
    seg = boundary_segments(SceneMap([star]))
    xy = rng.uniform(-35.0, 35.0, (200, 2))
    states = np.concatenate((xy, rng.uniform(0, 30, (200, 1)), rng.uniform(-3, 3, (200, 1))), 1)
    extents = np.stack((rng.uniform(3, 6, 200), rng.uniform(1.5, 2.5, 200)), 1)
    ahead = rng.uniform(0.0, 10.0, 200)
    got = reach(states, extents, seg, 15.0, ahead)
    for b, (x, y) in enumerate(states[:, :2]):
        for s, (a, e) in enumerate(seg):
            gap = shapely.LineString([a, e]).distance(shapely.Point(x, y))
            t = (e - a) / np.hypot(*(e - a))
            beyond = (x - a[0]) * t[1] - (y - a[1]) * t[0]  # n·(p − a), n = (t_y, −t_x)
            if abs(gap - 15.0 - ahead[b]) > 1e-9 and abs(beyond - extents[b, 1] / 2) > 1e-9:
                assert got[b, s] == (gap <= 15.0 + ahead[b] and beyond <= extents[b, 1] / 2)
    assert 0 < got.sum() < got.size


def test_each_agent_gets_the_rows_of_its_arc_with_the_most_room():
    """pick_arcs against numpy: the least room over the used rows (+inf without any), the first
    arc of the most on a tie, and whether every arc's least room is below zero."""
    from racbf.control.road_kernel import pick_arcs

    rng = np.random.default_rng(3)
    for trial in range(200):
        candidates, num = int(rng.integers(1, 4)), int(rng.integers(1, 6))
        width = int(rng.integers(0, 7))
        total = candidates * num
        lg = rng.normal(size=(total, width, 2))
        offset = rng.normal(size=(total, width))
        mask = rng.random((total, width)) < 0.7
        room = np.round(rng.normal(0.2, 1.0, (total, width)), 1)  # ties between arcs
        if trial % 5 == 0:  # every arc the first one's rooms: ties everywhere
            room[num:] = np.tile(room[:num], (candidates - 1, 1))
            mask[num:] = np.tile(mask[:num], (candidates - 1, 1))
        *picked, off = pick_arcs(lg, offset, mask, room, candidates)
        least = np.where(mask, room, np.inf).min(-1) if width else np.full(total, np.inf)
        least = least.reshape(candidates, num)
        pick = least.argmax(0) * num + np.arange(num)
        for got, want in zip(picked, (lg, offset, mask, room), strict=True):
            assert got.tobytes() == want[pick].tobytes()
        np.testing.assert_array_equal(off, (least < 0).all(0))


@pytest.mark.parametrize("brake", [0.0, 6.0])
def test_backup_arcs_compiled_are_the_numpy_curvature(brake):
    """backup_arcs' compiled pass against route_curvature's numpy expressions, bit for bit:
    curved and kinked routes, agents on and off them, forward and reversing, slow and fast,
    the span's floor and the curvature's clip both reached."""
    from racbf.control.road import backup_arcs

    rng = np.random.default_rng(11)
    a = np.radians(np.linspace(0.0, 200.0, 300))
    curve = Route(np.stack((30.0 * np.cos(a), 30.0 * np.sin(a)), -1), np.full(300, 20.0))
    hairpin = Route(np.array([[0.0, 0.0], [20.0, 0.0], [21.0, 1.5], [0.0, 3.0]]), np.full(4, 9.0))
    config = RoadConfig(brake=brake)
    for route in (curve, hairpin):
        lo, hi = route.points.min(0) - 5.0, route.points.max(0) + 5.0
        states = np.column_stack(
            (
                rng.uniform(lo[0], hi[0], 64),
                rng.uniform(lo[1], hi[1], 64),
                rng.choice([-6.0, -0.3, 0.0, 0.5, 4.0, 25.0], 64),
                rng.uniform(-np.pi, np.pi, 64),
            )
        )
        arcs = backup_arcs(route, states, 1.0, config)
        assert arcs.shape == (64, 2)
        np.testing.assert_array_equal(arcs[:, 0], 0.0)
        np.testing.assert_array_equal(arcs[:, 1], route_curvature(route, states, 1.0, config))
