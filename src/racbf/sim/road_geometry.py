"""Maps and routes from highway-env road networks (paper Sec. V-C).

- :func:`scene_map_from_road`: a network's lanes (centerline and boundaries) and drivable
  polygons as a :class:`~racbf.data.scene.SceneMap`, for rasters and the off-road metric;
- :func:`route_from_lanes`, :func:`merge_route`, :func:`overtake_route`: the ego's planned
  route as a :class:`~racbf.agents.nominal.Route` (a polyline with speed limits).
"""

from __future__ import annotations

import numpy as np
import shapely
from highway_env.road.lane import AbstractLane, StraightLane
from highway_env.road.road import RoadNetwork

from racbf.data.route import Route
from racbf.data.scene import Lane, SceneMap

ROUTE_AHEAD_M = 450.0  # more than the ego can cover in 10 s
JOIN_OVERLAP_M = 3.0  # drivable polygons go on this far along a lane where it joins the next


def lane_points(
    lane: AbstractLane, s0: float, s1: float, lateral: float = 0.0, spacing: float = 1.0
) -> np.ndarray:
    """``[P, 2]`` points of a lane between arc lengths s0 < s1 at a lateral offset."""
    if type(lane) is StraightLane:
        s = np.array([s0, s1])
    else:
        s = np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / spacing)) + 1))
    return np.array([lane.position(float(si), lateral) for si in s])


def _crop(lane: AbstractLane, window: np.ndarray) -> tuple[float, float] | None:
    """Arc-length range of a lane inside the box ``window = [xmin, ymin, xmax, ymax]``."""
    if type(lane) is not StraightLane:
        return 0.0, float(lane.length)
    corners = np.array(
        [
            [window[0], window[1]],
            [window[0], window[3]],
            [window[2], window[1]],
            [window[2], window[3]],
        ]
    )
    s = (corners - lane.start) @ lane.direction
    s0, s1 = max(0.0, float(s.min())), min(float(lane.length), float(s.max()))
    return (s0, s1) if s1 - s0 > 1.0 else None


def scene_map_from_road(network: RoadNetwork, window: np.ndarray) -> SceneMap:
    """Lanes (centerline, left/right boundaries) and lane polygons as drivable areas.

    Left is +lateral in highway-env's lane frame; straight lanes are cropped to ``window``.
    There are no crossings on highway-env roads.
    """
    lanes, areas = [], []
    entered = {end for tos in network.graph.values() for end in tos}
    for (start, end, k), lane in network.lanes_dict().items():
        span = _crop(lane, window)
        if span is None:
            continue
        half = 0.5 * lane.width_at(0.0)
        center = lane_points(lane, *span)
        left, right = lane_points(lane, *span, half), lane_points(lane, *span, -half)
        lanes.append(Lane(center, left, right, lane_id=f"{start}-{end}-{k}"))
        # highway-env joins some lanes with small gaps (roundabout entries end on the ring's
        # edge): drivable polygons go on along the lane by JOIN_OVERLAP_M where it connects
        s0 = span[0] - JOIN_OVERLAP_M * (start in entered and span[0] == 0.0)
        s1 = span[1] + JOIN_OVERLAP_M * (end in network.graph and span[1] == lane.length)
        left, right = lane_points(lane, s0, s1, half), lane_points(lane, s0, s1, -half)
        areas.append(np.vstack([left, right[::-1]]))
    return SceneMap(drivable_areas=areas + junction_patches(network), lanes=lanes, crossings=[])


def junction_patches(network: RoadNetwork, max_gap: float = 12.0) -> list[np.ndarray]:
    """Convex patches bridging the gap between the end of a lane and the start of each lane
    that continues it (highway-env leaves such gaps where roundabout entries and exits meet
    the ring); lanes that join exactly get none."""
    patches = []
    for tos in network.graph.values():
        for end, lanes_in in tos.items():
            for lane_in in lanes_in:
                half = 0.5 * lane_in.width_at(lane_in.length)
                tail = [lane_in.position(lane_in.length, d) for d in (half, -half)]
                for lanes_out in network.graph.get(end, {}).values():
                    for lane_out in lanes_out:
                        gap = np.linalg.norm(
                            lane_out.position(0.0, 0.0) - lane_in.position(lane_in.length, 0.0)
                        )
                        if not 0.5 < gap < max_gap:
                            continue
                        w = 0.5 * lane_out.width_at(0.0)
                        head = [lane_out.position(0.0, d) for d in (-w, w)]
                        hull = shapely.MultiPoint(np.array(tail + head)).convex_hull
                        if hull.area > 0.1:
                            patches.append(np.array(hull.exterior.coords)[:-1])
    return patches


def _next_lane_id(network: RoadNetwork, edge: tuple[str, str], after: np.ndarray | None) -> int:
    """Lane of ``edge`` whose start is closest to the previous lane's end (highway-env's rule)."""
    lanes = network.graph[edge[0]][edge[1]]
    if after is None or len(lanes) == 1:
        return 0
    return int(np.argmin([np.linalg.norm(lane.position(0.0, 0.0) - after) for lane in lanes]))


def extend_straight(points: np.ndarray, length: float) -> np.ndarray:
    """Append a straight continuation of ``length`` m along the last segment."""
    d = points[-1] - points[-2]
    d = d / max(float(np.linalg.norm(d)), 1e-9)
    extra = points[-1] + np.outer(np.arange(1.0, length + 1.0), d)
    return np.vstack([points, extra])


def route_from_lanes(network: RoadNetwork, lanes: list[tuple], s_start: float) -> Route:
    """The polyline of a highway-env lane route from arc length ``s_start`` of its first lane.

    ``lanes`` are highway-env lane indices (``(from, to, id)``; id None picks the lane that
    continues the previous one). The route is then extended straight to ``ROUTE_AHEAD_M``.
    """
    pieces, limits, end = [], [], None
    for n, (a, b, k) in enumerate(lanes):
        k = _next_lane_id(network, (a, b), end) if k is None else k
        lane = network.get_lane((a, b, k))
        s0 = s_start if n == 0 else 0.0
        s1 = min(float(lane.length), s0 + ROUTE_AHEAD_M)
        pts = (
            lane_points(lane, s0, s1)
            if type(lane) is not StraightLane
            else np.array([lane.position(s, 0.0) for s in np.append(np.arange(s0, s1, 1.0), s1)])
        )
        pieces.append(pts)
        limits.append(np.full(len(pts), lane.speed_limit or 20.0))
        end = pts[-1]
    points, speed = np.vstack(pieces), np.concatenate(limits)
    return finish_route(points, speed)


def finish_route(points: np.ndarray, speed: np.ndarray) -> Route:
    """A route through ``points [P, 2]`` with limits ``speed [P]``: near-duplicate points
    dropped, extended straight to at least ``ROUTE_AHEAD_M`` (and by 50 m or more)."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 0.05])
    points, speed = points[keep], speed[keep]
    length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    extra = max(ROUTE_AHEAD_M - length, 50.0)
    points = extend_straight(points, extra)
    speed = np.concatenate([speed, np.full(len(points) - len(speed), speed[-1])])
    return Route(points, speed)


def lane_change(
    lane_a: AbstractLane, lane_b: AbstractLane, s0: float, s1: float, begin: float, end: float
) -> np.ndarray:
    """``[P, 2]`` path over arc lengths [s0, s1] of two parallel lanes that moves from lane a to
    lane b between ``begin`` and ``end`` (smoothstep blend of the two centerlines)."""
    s = np.append(np.arange(s0, s1, 1.0), s1)
    w = np.clip((s - begin) / (end - begin), 0.0, 1.0)
    w = w * w * (3.0 - 2.0 * w)
    return np.array(
        [
            (1 - wi) * lane_a.position(si, 0.0) + wi * lane_b.position(si, 0.0)
            for si, wi in zip(s, w, strict=True)
        ]
    )


def merge_route(network: RoadNetwork, s_start: float) -> Route:
    """Ramp, then a lane change from the acceleration lane into the right lane."""
    ramp = route_from_lanes(network, [("j", "k", 0), ("k", "b", 0)], s_start)
    ramp_pts = ramp.points[: np.flatnonzero(ramp.points[:, 0] <= 230.0).max() + 1]
    accel_lane, target = network.get_lane(("b", "c", 2)), network.get_lane(("b", "c", 1))
    merge = lane_change(accel_lane, target, 0.0, float(accel_lane.length), 10.0, 50.0)
    after = network.get_lane(("c", "d", 1))
    rest = np.array([after.position(si, 0.0) for si in np.arange(0.0, after.length, 1.0)])
    points = np.vstack([ramp_pts, merge, rest])
    return finish_route(points, np.full(len(points), float(target.speed_limit)))


def overtake_route(
    network: RoadNetwork, lane_index: tuple, target_index: tuple, s_start: float, change_at: float
) -> Route:
    """Straight lane, then a 35 m lane change to an adjacent lane at ``change_at``."""
    lane, target = network.get_lane(lane_index), network.get_lane(target_index)
    points = lane_change(
        lane, target, s_start, s_start + ROUTE_AHEAD_M, change_at, change_at + 35.0
    )
    return finish_route(points, np.full(len(points), float(target.speed_limit)))
