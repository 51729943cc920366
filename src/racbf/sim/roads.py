"""highway-env's roads, vectorised: the same rules at a fraction of the cost (paper Sec. V-C).

- :class:`TrafficNetwork`: highway-env's road network with the closest-lane search pruned;
- :class:`TrafficRoad`: its road with the neighbour search and collision pre-check vectorised;
- :class:`PriorityRoad` / :class:`IntersectionRoad`: its right-of-way rules, checked at 5 Hz,
  never stopping a car inside the intersection.

Same results as highway-env's own classes, checked against them in the tests.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark


def lane_coordinates(lane: AbstractLane, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(longitudinal, lateral) ``[N]`` of points ``xy [N, 2]`` on a lane: highway-env's
    ``local_coordinates`` for straight, sine and circular lanes, over many points at once."""
    kind = type(lane)
    if kind in (StraightLane, SineLane):
        delta = xy - lane.start
        s, lat = delta @ lane.direction, delta @ lane.direction_lateral
        if kind is SineLane:
            lat = lat - lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return s, lat
    if kind is CircularLane:
        rel = xy - lane.center
        phi = np.arctan2(rel[:, 1], rel[:, 0]) - lane.start_phase
        phi = np.remainder(phi + np.pi, 2 * np.pi) - np.pi
        return (
            lane.direction * phi * lane.radius,
            lane.direction * (lane.radius - np.hypot(rel[:, 0], rel[:, 1])),
        )
    coords = np.array([lane.local_coordinates(p) for p in xy]).reshape(-1, 2)
    return coords[:, 0], coords[:, 1]


class TrafficNetwork(RoadNetwork):
    """highway-env's road network; its closest-lane search skips lanes far from the point.

    highway-env's rule (min of |lateral| + overshoot + heading error over all lanes) is
    evaluated on the lanes whose bounding box, grown by ``MARGIN_M``, contains the point: a
    lane outside has a distance above ``MARGIN_M / 2``, so when a candidate is closer than
    that the answer is the same; otherwise all lanes are searched.
    """

    MARGIN_M = 16.0

    def __init__(self, graph: dict):
        super().__init__()
        self.graph = graph
        self._indexes = list(self.lanes_dict())
        self._rows = {index: k for k, index in enumerate(self._indexes)}
        self._lanes = [self.get_lane(i) for i in self._indexes]
        boxes = []
        for lane in self._lanes:
            straight = type(lane) is StraightLane
            s = np.linspace(0.0, lane.length, 2 if straight else int(lane.length // 2.0) + 2)
            half = lane.width_at(0.0) / 2
            pts = np.array([lane.position(si, d) for si in s for d in (-half, half)])
            boxes.append(np.concatenate([pts.min(0) - self.MARGIN_M, pts.max(0) + self.MARGIN_M]))
        self._boxes = np.array(boxes)

    def get_closest_lane_index(
        self, position: np.ndarray, heading: float | None = None
    ) -> LaneIndex:
        if len(self._lanes) <= 6:  # fewer lanes than the pre-check costs
            return super().get_closest_lane_index(position, heading)
        x, y = float(position[0]), float(position[1])
        b = self._boxes
        near = np.flatnonzero((b[:, 0] <= x) & (x <= b[:, 2]) & (b[:, 1] <= y) & (y <= b[:, 3]))
        groups: list[list[int]] = [near.tolist(), list(range(len(self._lanes)))]
        for rows in groups:
            dist = [self._lanes[k].distance_with_heading(position, heading) for k in rows]
            if dist and min(dist) < self.MARGIN_M / 2:
                return self._indexes[rows[int(np.argmin(dist))]]
        return self._indexes[int(np.argmin(dist))]

    def row(self, index: LaneIndex) -> int:
        """Row of a lane index (its position in ``lanes_dict``)."""
        return self._rows[tuple(index)]


class TrafficRoad(Road):
    """highway-env's road with its neighbour search and collision pre-check vectorised.

    Same rules as :class:`highway_env.road.road.Road`: the front/rear vehicles of a lane are
    the nearest ones within its width + 1 m, and collisions are checked exactly (by
    highway-env) for every pair whose bounding circles can touch within the step.
    """

    def __init__(
        self,
        network: TrafficNetwork,
        vehicles: list,
        road_objects: list,
        np_random: np.random.Generator,
        record_history: bool = False,
    ):
        super().__init__(network, vehicles, road_objects, np_random, record_history)
        self._positions: tuple | None = None  # everyone's positions until someone moves

    def act(self) -> None:
        self._positions = None
        super().act()

    def step(self, dt: float) -> None:
        self._positions = None
        for vehicle in self.vehicles:
            vehicle.step(dt)
        movers = self.vehicles
        if len(movers) > 1:
            xy = np.array([v.position for v in movers])
            diag = np.array([v.diagonal for v in movers])
            speed = np.abs(np.array([v.speed for v in movers]))
            dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
            reach = (diag[:, None] + diag[None]) / 2 + speed[:, None] * dt + 1e-6
            for i, j in zip(*np.nonzero(np.triu(dist <= reach, 1)), strict=True):
                movers[i].handle_collisions(movers[j], dt)
        for vehicle in movers:
            for other in self.objects:
                vehicle.handle_collisions(other, dt)
        self._positions = None

    def _everyone(self) -> tuple[list, np.ndarray, dict[int, int], dict]:
        """(everyone, positions ``[M, 2]``, row of each object id, per-lane cache)."""
        key = tuple(map(id, self.vehicles)) + tuple(map(id, self.objects))
        if self._positions is None or self._positions[0] != key:
            others = [v for v in self.vehicles + self.objects if not isinstance(v, Landmark)]
            xy = np.array([v.position for v in others], dtype=float).reshape(-1, 2)
            self._positions = (key, others, xy, {id(v): k for k, v in enumerate(others)}, {})
        return self._positions[1:]

    def _on_lane(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """(s ``[M]``, on-lane ``[M]``) of everyone on lane ``row``, cached until they move."""
        _others, xy, _, cache = self._everyone()
        if row not in cache:
            lane = self.network._lanes[row]
            s, lat = lane_coordinates(lane, xy)
            on = (
                (np.abs(lat) <= lane.width_at(0.0) / 2 + 1)
                & (-AbstractLane.VEHICLE_LENGTH <= s)
                & (s < lane.length + AbstractLane.VEHICLE_LENGTH)
            )
            cache[row] = (s, on)
        return cache[row]

    def neighbour_vehicles(
        self, vehicle: Vehicle, lane_index: LaneIndex = None
    ) -> tuple[Vehicle | None, Vehicle | None]:
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        row = self.network.row(lane_index)
        others, _, where, _ = self._everyone()
        s_v, on = self._on_lane(row)
        me = where.get(id(vehicle))
        if me is None:
            xy = np.asarray(vehicle.position, dtype=float)[None]
            s = float(lane_coordinates(self.network._lanes[row], xy)[0][0])
        else:
            s = s_v[me]
            on = on.copy()
            on[me] = False
        front = np.flatnonzero(on & (s_v >= s))
        rear = np.flatnonzero(on & (s_v < s))
        v_front = v_rear = None
        if len(front):
            v_front = others[front[s_v[front] == s_v[front].min()][-1]]  # highway-env: last tie
        if len(rear):
            v_rear = others[rear[s_v[rear] == s_v[rear].max()][0]]
        return v_front, v_rear


class PriorityRoad(TrafficRoad):
    """highway-env's right-of-way rules (:class:`RegulatedRoad`), checked 5 times a second.

    When two vehicles' constant-speed predictions over 3 s conflict, the one on the
    lower-priority lane (or behind) stops; a vehicle already inside the conflict area
    (:meth:`in_junction`) is never the one stopped.
    """

    REGULATION_FREQUENCY = 5
    YIELD_DURATION = 0.0
    HORIZON_TIMES = np.arange(0.25, 3.0, 0.25)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.steps = 0

    def step(self, dt: float) -> None:
        self.steps += 1
        if self.steps % int(1 / dt / self.REGULATION_FREQUENCY) == 0:
            self.enforce_road_rules()
        super().step(dt)

    def enforce_road_rules(self) -> None:
        for v in self.vehicles:
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    v.target_speed = v.lane.speed_limit
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        movers = [v for v in self.vehicles if isinstance(v, Vehicle)]
        if len(movers) < 2:
            return
        paths = [_predict(v, self.HORIZON_TIMES) for v in movers]
        xy = np.array([np.array(p[0], dtype=float).reshape(-1, 2) for p in paths])  # [N, K, 2]
        length = np.array([v.LENGTH for v in movers])
        close = np.linalg.norm(xy[:, None] - xy[None], axis=-1) <= length[:, None, None]
        for i, j in zip(*np.nonzero(np.triu(close.any(-1), 1)), strict=True):
            if _conflict(movers[i], movers[j], paths[i], paths[j], np.flatnonzero(close[i, j])):
                self._make_yield(self._who_yields(movers[i], movers[j]))

    def in_junction(self, vehicle: Vehicle) -> bool:
        """Whether a vehicle is already inside the conflict area (it then clears it)."""
        return False

    def _who_yields(self, v1: Vehicle, v2: Vehicle) -> Vehicle:
        in1, in2 = self.in_junction(v1), self.in_junction(v2)
        if in1 != in2:
            return v2 if in1 else v1
        return RegulatedRoad.respect_priorities(v1, v2)

    @staticmethod
    def _make_yield(vehicle: Vehicle | None) -> None:
        if isinstance(vehicle, ControlledVehicle) and not isinstance(vehicle, MDPVehicle):
            vehicle.target_speed = 0
            vehicle.is_yielding = True
            vehicle.yield_timer = 0


class IntersectionRoad(PriorityRoad):
    """Intersection rules: a vehicle already inside the intersection is never stopped there."""

    def in_junction(self, vehicle: Vehicle) -> bool:
        return bool(vehicle.lane_index) and vehicle.lane_index[0].startswith("ir")


def _predict(vehicle: Vehicle, times: np.ndarray) -> tuple[list, list]:
    """Constant-speed prediction along the vehicle's route (straight on if highway-env's route
    lookup fails, which it does on roads with fewer lanes than the current one)."""
    try:
        return vehicle.predict_trajectory_constant_speed(times)
    except IndexError:
        d = vehicle.direction
        return [vehicle.position + vehicle.speed * t * d for t in times], [vehicle.heading] * len(
            times
        )


def _conflict(v1: Vehicle, v2: Vehicle, path1: tuple, path2: tuple, times: np.ndarray) -> bool:
    """highway-env's conflict test at the prediction ``times`` where the two are within v1's
    length: their 1.5 × length boxes intersect."""
    for k in times:
        box1 = (path1[0][k], 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, path1[1][k])
        box2 = (path2[0][k], 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, path2[1][k])
        if utils.rotated_rectangles_intersect(box1, box2):
            return True
    return False


def traffic_road(road: Road, kind: type[TrafficRoad] = TrafficRoad) -> TrafficRoad:
    """The same road (network, vehicles, objects, random generator) as a ``kind`` road."""
    return kind(
        TrafficNetwork(road.network.graph),
        road.vehicles,
        road.objects,
        road.np_random,
        road.record_history,
    )
