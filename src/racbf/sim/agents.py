"""The traffic around the ego in closed loop (paper Sec. V-C): who moves the other agents.

- :class:`HighwayTraffic`: highway-env's IDM/MOBIL drivers (and its intersection rules) on a
  highway-env road; the ego is a :class:`UnicycleEgo` in that road whose pose comes from our
  unicycle model each step, so the other drivers see it and react to it.
- :class:`LogTraffic`: a recorded :class:`~racbf.data.scene.Scene`; the others either replay
  the log (``"replay"``) or drive along their logged paths with IDM speed control (``"idm"``,
  reactive: the ego and every other agent can be their leader).

Both expose ``agents() -> AgentStates`` (everyone but the ego, now) and ``step(ego_next)``.
States are (x, y, v, θ) with θ continuous (not wrapped).

highway-env pieces: :class:`HumanDriver` (its IDM/MOBIL driver without two 10 Hz artefacts),
:class:`TrafficRoad` / :class:`TrafficNetwork` (its road with the neighbour search, collision
pre-check and closest-lane search vectorised or pruned — same results, checked against
highway-env in the tests) and :class:`PriorityRoad` (its right-of-way rules, checked at 5 Hz,
never stopping a car inside the intersection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env import utils
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from racbf.control.nominal import NominalConfig, Route, idm_acceleration, leader_gap
from racbf.data.scene import Scene

OTHERS_MODES = ("replay", "idm")
EGO_ID = "ego"  # the ego's agent id in every recorded scene


@dataclass(frozen=True)
class AgentStates:
    """Agents present at one instant: ``ids``/``types`` (N), ``extents [N, 2]``,
    ``states [N, 4]``."""

    ids: tuple[str, ...]
    types: tuple[str, ...]
    extents: np.ndarray
    states: np.ndarray


class UnicycleEgo(Vehicle):
    """A highway-env vehicle moved by our unicycle model (eq. 10), not by highway-env.

    Each step the rollout hands it the next state with :meth:`set_next_state`; highway-env's
    drivers read its pose, speed, lane and ``target_speed`` (MOBIL and IDM estimate its
    behaviour from it) like any other car's. Collision pushes (``impact``) are ignored.
    """

    def __init__(self, road: Road, state: np.ndarray, route: Route, target_speed: float):
        super().__init__(road, state[:2], heading=float(state[3]), speed=float(state[2]))
        self.route = None  # highway-env's lane route: the ego plans its own (``planned``)
        self.planned = route
        self.target_speed = target_speed
        self._next: np.ndarray | None = None

    def act(self, action: dict | str | None = None) -> None:
        """The ego's input comes from the rollout's controller."""

    def set_next_state(self, state: np.ndarray) -> None:
        """Pose (x, y, v, θ) to take at the next :meth:`step`."""
        self._next = np.asarray(state, dtype=float)

    def step(self, dt: float) -> None:
        if self._next is not None:
            self.position = self._next[:2].copy()
            self.speed = float(self._next[2])
            self.heading = float(self._next[3])
            self._next = None
        self.impact = None
        self.on_state_update()

    def predict_trajectory_constant_speed(
        self, times: np.ndarray
    ) -> tuple[list[np.ndarray], list[float]]:
        """Constant speed along its planned route (what intersection rules assume of it)."""
        s0 = float(self.planned.project(self.position[None])[0][0])
        s = s0 + self.speed * np.asarray(times)
        arc = self.planned.arc_length
        xs = np.interp(s, arc, self.planned.points[:, 0])
        ys = np.interp(s, arc, self.planned.points[:, 1])
        ahead = np.interp(s + 0.5, arc, self.planned.points[:, 0]) - xs
        ahead_y = np.interp(s + 0.5, arc, self.planned.points[:, 1]) - ys
        headings = np.arctan2(ahead_y, ahead)
        return [np.array(p) for p in zip(xs, ys, strict=True)], list(headings)


class HumanDriver(IDMVehicle):
    """highway-env's IDM/MOBIL driver, without two artefacts of its Euler step at 10 Hz.

    A driver told to stop (``target_speed`` 0, when it yields) holds still instead of IDM's
    0/0 free-road term pushing it back and forth, and no driver rolls backwards by braking.
    Its IDM parameters are highway-env's defaults, held on this class so that environments
    editing ``IDMVehicle``'s class-wide do not change them.
    """

    DISTANCE_WANTED = 5.0 + ControlledVehicle.LENGTH
    COMFORT_ACC_MAX = 3.0
    COMFORT_ACC_MIN = -5.0

    def acceleration(self, ego_vehicle: ControlledVehicle, front_vehicle: Vehicle = None,
                     rear_vehicle: Vehicle = None) -> float:
        acc = super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        if ego_vehicle is self and self.target_speed <= 0.1:
            acc = min(acc, 0.0)
        return acc

    def step(self, dt: float) -> None:
        if not self.crashed and self.speed >= 0.0:
            self.action["acceleration"] = max(float(self.action["acceleration"]), -self.speed / dt)
        super().step(dt)


class IntersectionDriver(HumanDriver):
    """The intersection's drivers: ``intersection-v0`` sets their IDM parameters class-wide
    (jam distance 7 m, comfortable accelerations +6 / −3 m/s²), here on this class only."""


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
        return (lane.direction * phi * lane.radius,
                lane.direction * (lane.radius - np.hypot(rel[:, 0], rel[:, 1])))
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

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None
                               ) -> LaneIndex:
        if len(self._lanes) <= 6:  # fewer lanes than the pre-check costs
            return super().get_closest_lane_index(position, heading)
        x, y = float(position[0]), float(position[1])
        b = self._boxes
        near = np.flatnonzero((b[:, 0] <= x) & (x <= b[:, 2]) & (b[:, 1] <= y) & (y <= b[:, 3]))
        for rows in (near, range(len(self._lanes))):
            dist = [self._lanes[k].distance_with_heading(position, heading) for k in rows]
            if dist and min(dist) < self.MARGIN_M / 2:
                return self._indexes[list(rows)[int(np.argmin(dist))]]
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

    def __init__(self, network: TrafficNetwork, vehicles: list, road_objects: list,
                 np_random: np.random.Generator, record_history: bool = False):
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
            on = ((np.abs(lat) <= lane.width_at(0.0) / 2 + 1)
                  & (-AbstractLane.VEHICLE_LENGTH <= s)
                  & (s < lane.length + AbstractLane.VEHICLE_LENGTH))
            cache[row] = (s, on)
        return cache[row]

    def neighbour_vehicles(self, vehicle: Vehicle, lane_index: LaneIndex = None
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
        return [vehicle.position + vehicle.speed * t * d for t in times], \
            [vehicle.heading] * len(times)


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
    return kind(TrafficNetwork(road.network.graph), road.vehicles, road.objects, road.np_random,
                road.record_history)


def vehicle_id(vehicle: object, counter: list[int]) -> str:
    """A stable id for a highway-env object, stored on it (object ids can be reused)."""
    tag = getattr(vehicle, "_racbf_id", None)
    if tag is None:
        prefix = "v" if isinstance(vehicle, Vehicle) else "obstacle"
        tag = f"{prefix}{counter[0]}"
        counter[0] += 1
        vehicle._racbf_id = tag
    return tag


class HighwayTraffic:
    """highway-env's drivers stepping at ``dt`` (simulation = policy = recording frequency).

    Args:
        env: a reset highway-env environment whose ``controlled_vehicles`` hold the ego.
        ego: the :class:`UnicycleEgo` (closed loop), or None when every vehicle is one of
            highway-env's drivers (demonstrations); ``human_ego`` then names the ``"ego"``.
        spawn_every: steps between highway-env's vehicle spawns/clears (intersection only).
    """

    def __init__(self, env: AbstractEnv, dt: float, ego: UnicycleEgo | None = None,
                 human_ego: Vehicle | None = None, spawn_every: int = 0,
                 spawn_probability: float = 0.0):
        self.env, self.dt, self.ego = env, dt, ego
        self.spawn_every, self.spawn_probability = spawn_every, spawn_probability
        self._counter = [0]
        self._steps = 0
        if human_ego is not None:
            human_ego._racbf_id = EGO_ID

    def agents(self) -> AgentStates:
        road = self.env.road
        movers = [v for v in road.vehicles if v is not self.ego]
        objects = movers + list(road.objects)
        ids = tuple(vehicle_id(v, self._counter) for v in objects)
        types = tuple("vehicle" if isinstance(v, Vehicle) else "other" for v in objects)
        extents = np.array([[v.LENGTH, v.WIDTH] for v in objects], dtype=float).reshape(-1, 2)
        states = np.array([[v.position[0], v.position[1], v.speed, v.heading] for v in objects],
                          dtype=float).reshape(-1, 4)
        return AgentStates(ids, types, extents, states)

    def step(self, ego_next: np.ndarray | None = None) -> None:
        """Everyone decides on the current state (the ego's included), then all move by dt."""
        if self.ego is not None:
            self.ego.set_next_state(ego_next)
        road = self.env.road
        road.act()
        road.step(self.dt)
        self._steps += 1
        if self.spawn_every and self._steps % self.spawn_every == 0:
            self.env._clear_vehicles()
            self.env._spawn_vehicle(spawn_probability=self.spawn_probability)


def resample_path(points: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Polyline ``[K, 2]`` -> points every ``spacing`` m along it (duplicates removed)."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-3])
    points = points[keep]
    if len(points) < 2:
        return points
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    s = np.append(np.arange(0.0, arc[-1], spacing), arc[-1])
    s = s[np.concatenate([[True], np.diff(s) > 1e-3])]
    return np.stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])], -1)


def interpolate_states(scene: Scene, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Scene states at time ``t`` by linear interpolation -> (``[A, 4]``, valid ``[A]``)."""
    stamps = scene.timestamps
    i = int(np.clip(np.searchsorted(stamps, t, side="right") - 1, 0, len(stamps) - 1))
    if i == len(stamps) - 1 or abs(t - stamps[i]) < 1e-9:
        return scene.states[:, i].copy(), scene.valid[:, i].copy()
    w = (t - stamps[i]) / (stamps[i + 1] - stamps[i])
    s0, s1 = scene.states[:, i], scene.states[:, i + 1]
    dtheta = np.angle(np.exp(1j * (s1[:, 3] - s0[:, 3])))
    out = s0 + w * (s1 - s0)
    out[:, 3] = s0[:, 3] + w * dtheta
    return out, scene.valid[:, i] & scene.valid[:, i + 1]


@dataclass
class _PathDriver:
    """One logged agent driving its logged path with IDM (state: arc length s, speed v)."""

    index: int
    route: Route
    start_time: float
    s: float = 0.0
    v: float = 0.0
    active: bool = False
    done: bool = False

    def state(self) -> np.ndarray:
        p = self.route.point_at(self.s)
        ahead = self.route.point_at(self.s + 0.5) - self.route.point_at(self.s - 0.5)
        return np.array([p[0], p[1], self.v, np.arctan2(ahead[1], ahead[0])])


class LogTraffic:
    """The other agents of a logged scene, replayed or driven along their paths by IDM.

    In ``"idm"`` mode vehicles and cyclists that move in the log (path ≥ 2 m) follow their
    logged path from their first valid time, with IDM (no extra acceleration) toward a desired
    speed equal to their highest logged speed; they leave at the end of their path. Parked
    vehicles, pedestrians and other agents replay the log in both modes.
    """

    def __init__(self, scene: Scene, ego_index: int, mode: str, dt: float, start_time: float,
                 config: NominalConfig | None = None):
        if mode not in OTHERS_MODES:
            raise ValueError(f"others must be one of {OTHERS_MODES}, got {mode!r}")
        self.scene, self.ego_index, self.mode, self.dt = scene, ego_index, mode, dt
        self.time = start_time
        self.config = config or NominalConfig(extra_accel=0.0)
        self.ego_state: np.ndarray | None = None
        self.drivers = self._make_drivers() if mode == "idm" else {}
        # a logged agent called "ego" that is not the rollout's ego keeps its track as "log-ego"
        self.names = [f"log-{a}" if a == EGO_ID and i != ego_index else a
                      for i, a in enumerate(scene.agent_ids)]

    def _make_drivers(self) -> dict[int, _PathDriver]:
        drivers = {}
        sc = self.scene
        for a in range(sc.num_agents):
            if a == self.ego_index or sc.agent_types[a] not in ("vehicle", "cyclist"):
                continue
            valid = sc.valid[a] & (sc.timestamps >= self.time - 1e-9)
            if valid.sum() < 2:
                continue
            path = resample_path(sc.states[a, valid, :2])
            if len(path) < 3:
                continue
            limit = max(float(np.abs(sc.states[a, valid, 2]).max()), 0.5)
            route = Route(path, np.full(len(path), limit))
            first = int(np.flatnonzero(valid)[0])
            drivers[a] = _PathDriver(a, route, float(sc.timestamps[first]),
                                     v=max(float(sc.states[a, first, 2]), 0.0))
        return drivers

    def agents(self) -> AgentStates:
        states, valid = interpolate_states(self.scene, self.time)
        for a, d in self.drivers.items():
            valid[a] = d.active and not d.done
            if valid[a]:
                states[a] = d.state()
        valid[self.ego_index] = False
        idx = np.flatnonzero(valid)
        sc = self.scene
        return AgentStates(tuple(self.names[i] for i in idx),
                           tuple(sc.agent_types[i] for i in idx),
                           sc.extents[idx].astype(float), states[idx].astype(float))

    def step(self, ego_next: np.ndarray | None = None) -> None:
        """Drivers decide on the current state (ego included), then everyone moves by dt."""
        if self.drivers:
            now = self.agents()
            ego = self.ego_state
            if ego is not None:
                others = np.vstack([now.states, ego[None]])
                ext = np.vstack([now.extents, self.scene.extents[self.ego_index][None]])
            else:
                others, ext = now.states, now.extents
            for d in self.drivers.values():
                self._advance(d, others, ext)
        self.time += self.dt
        self.ego_state = None if ego_next is None else np.asarray(ego_next, dtype=float)

    def _advance(self, d: _PathDriver, others: np.ndarray, extents: np.ndarray) -> None:
        if d.done:
            return
        if not d.active:
            if self.time + self.dt >= d.start_time - 1e-9:
                d.active = True
            return
        me = d.state()
        near = np.linalg.norm(others[:, :2] - me[:2], axis=1)
        keep = (near > 1e-6) & (near < self.config.leader_range + 10.0)
        extent = self.scene.extents[d.index]
        leader = leader_gap(me, extent, d.s, others[keep], extents[keep], d.route, self.config)
        acc = idm_acceleration(d.v, float(d.route.speed_limits[0]), leader, self.config)
        acc = max(acc, -d.v / self.dt, self.config.bounds.accel[0])
        d.s += d.v * self.dt + 0.5 * acc * self.dt**2
        d.v = max(d.v + acc * self.dt, 0.0)
        d.done = d.s >= d.route.length
