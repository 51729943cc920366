"""The traffic around the ego in closed loop (paper Sec. V-C): who moves the other agents.

- :class:`HighwayTraffic`: highway-env's IDM/MOBIL drivers (and its intersection rules) on a
  highway-env road; the ego is a :class:`UnicycleEgo` in that road whose pose comes from our
  unicycle model each step, so the other drivers see it and react to it.
- :class:`~racbf.sim.log_traffic.LogTraffic`: a recorded :class:`~racbf.data.scene.Scene`
  (its own module).

Both expose ``agents() -> AgentStates`` (everyone but the ego, now) and ``step(ego_next)``.
States are (x, y, v, θ) with θ continuous (not wrapped).

highway-env pieces: :class:`HumanDriver` (its IDM/MOBIL driver without two 10 Hz artefacts);
its roads, vectorised, are in :mod:`racbf.sim.roads`.
"""

from __future__ import annotations

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

from racbf.data.recording import AgentStates
from racbf.data.route import Route

EGO_ID = "ego"  # the ego's agent id in every recorded scene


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

    def acceleration(
        self,
        ego_vehicle: ControlledVehicle,
        front_vehicle: Vehicle = None,
        rear_vehicle: Vehicle = None,
    ) -> float:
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


def vehicle_id(vehicle: RoadObject, counter: list[int]) -> str:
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

    def __init__(
        self,
        env: AbstractEnv,
        dt: float,
        ego: UnicycleEgo | None = None,
        human_ego: Vehicle | None = None,
        spawn_every: int = 0,
        spawn_probability: float = 0.0,
    ):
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
        states = np.array(
            [[v.position[0], v.position[1], v.speed, v.heading] for v in objects], dtype=float
        ).reshape(-1, 4)
        return AgentStates(ids, types, extents, states)

    def step(self, ego_next: np.ndarray | None = None) -> None:
        """Everyone decides on the current state (the ego's included), then all move by dt."""
        if self.ego is not None:
            assert ego_next is not None  # a closed-loop ego is always given its next state
            self.ego.set_next_state(ego_next)
        road = self.env.road
        road.act()
        road.step(self.dt)
        self._steps += 1
        if self.spawn_every and self._steps % self.spawn_every == 0:
            self.env._clear_vehicles()
            self.env._spawn_vehicle(spawn_probability=self.spawn_probability)
