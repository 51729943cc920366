"""Closed-loop scenarios (paper Sec. V-C): highway-env scenes fixed by seed, and logged scenes.

Four highway-env kinds (its environments ``intersection-v0``, ``merge-v0``, ``roundabout-v0``,
``highway-v0``, built directly from their classes, without rendering, stepped at 10 Hz):

- ``intersection``: the ego, first on the lowest-priority approach, goes straight, left or
  right through an unsignalised intersection; highway-env seeds up to 16 drivers (kept 15 m
  apart) and spawns one at 80 % every second.
- ``merge``: the ego comes up the on-ramp and must merge into a dense two-lane highway.
- ``roundabout``: the ego enters a two-lane roundabout with 4 extra circulating and entering
  cars beside highway-env's own (circulating traffic has the right of way), and leaves by a
  random exit.
- ``highway``: three lanes; the ego, behind a slower car, pulls out into an adjacent lane where
  faster cars come from behind.

The other drivers are highway-env's IDM/MOBIL vehicles (``density`` scales their number) with
highway-env's right-of-way rules at the intersection and roundabout (:mod:`racbf.sim.agents`,
:mod:`racbf.sim.roads`). The ego's route (its lane, its destination through the junction, its
merge or lane change; :mod:`racbf.sim.road_geometry`) is planned at the start; the human-like
driver of :mod:`racbf.agents.nominal` follows it without yielding, which is what makes it
collide.
:func:`build_world` turns a :class:`ScenarioSpec` (or a logged :class:`Scene`) into a
:class:`World`: the traffic, the ego's initial state, its planned route and the scene map.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from highway_env import utils
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.road import Road
from highway_env.vehicle.kinematics import Vehicle

from racbf.data.route import Route
from racbf.data.scene import Scene, SceneMap
from racbf.sim.agents import HighwayTraffic, HumanDriver, IntersectionDriver, UnicycleEgo
from racbf.sim.log_traffic import LogTraffic, resample_path
from racbf.sim.road_geometry import (
    finish_route,
    merge_route,
    overtake_route,
    route_from_lanes,
    scene_map_from_road,
)
from racbf.sim.roads import IntersectionRoad, PriorityRoad, traffic_road

KINDS = ("intersection", "merge", "roundabout", "highway")
EGO_EXTENT = np.array([Vehicle.LENGTH, Vehicle.WIDTH])
MAP_MARGIN_M = 400.0


@dataclass(frozen=True)
class ScenarioSpec:
    """One simulated scenario, fully determined by its fields.

    Attributes:
        kind: one of :data:`KINDS`.
        seed: highway-env's seed (initial traffic and all its random choices).
        duration_s: simulated time, s (paper: 10).
        dt: control and recording step, s (paper: 10 Hz).
        density: multiplies the number of other drivers.
    """

    kind: str
    seed: int
    duration_s: float = 10.0
    dt: float = 0.1
    density: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown scenario kind {self.kind!r}; known: {', '.join(KINDS)}")
        if not (self.dt > 0 and self.duration_s > 0 and self.density > 0):
            raise ValueError(f"scenario {self.scenario_id}: dt, duration_s and density must be > 0")

    @property
    def scenario_id(self) -> str:
        return f"sim-{self.kind}-{self.seed}"

    @property
    def num_steps(self) -> int:
        return round(self.duration_s / self.dt)


def make_scenario_set(
    n: int,
    seed: int = 0,
    *,
    kinds: tuple[str, ...] = KINDS,
    duration_s: float = 10.0,
    density: float = 1.0,
    purpose: str = "evaluation",
) -> list[ScenarioSpec]:
    """``n`` scenarios cycling ``kinds``, seeds drawn from ``seed`` (the same set every time).

    ``purpose="evaluation"`` gives even seeds and ``"demonstration"`` odd ones, so that
    training demonstrations (:mod:`racbf.sim.source`) never replay an evaluation scene.
    """
    if purpose not in ("evaluation", "demonstration"):
        raise ValueError(f"purpose must be 'evaluation' or 'demonstration', got {purpose!r}")
    draws = np.random.default_rng(seed).integers(0, 2**30, size=n)
    parity = 0 if purpose == "evaluation" else 1
    return [
        ScenarioSpec(kinds[i % len(kinds)], int(2 * d + parity), duration_s, 0.1, density)
        for i, d in enumerate(draws)
    ]


if TYPE_CHECKING:  # the mixins below extend a highway-env environment (untyped: Any here)
    from highway_env.envs.common.abstract import AbstractEnv as _EnvHost
else:
    _EnvHost = object


class _DeferredReset(_EnvHost):
    """highway-env resets in ``__init__``; skip that unseeded reset (we reset with a seed)."""

    def __init__(self, config: dict | None = None) -> None:
        self._constructing = True
        super().__init__(config=config)
        self._constructing = False

    def reset(self, **kwargs):
        if getattr(self, "_constructing", False):
            return None, {}
        return super().reset(**kwargs)


class IntersectionScenario(_DeferredReset, IntersectionEnv):
    """``intersection-v0`` with denser traffic, the ego first on its approach."""

    road: Road  # highway-env's, replaced by a TrafficRoad once built

    def _make_road(self) -> None:
        super()._make_road()
        self.road = traffic_road(self.road, IntersectionRoad)

    def _make_vehicles(self, n_vehicles: int = 10) -> None:
        super()._make_vehicles(n_vehicles)
        ego = self.vehicle
        s_ego = ego.lane.local_coordinates(ego.position)[0]
        self.road.vehicles = [
            v
            for v in self.road.vehicles
            if v is ego
            or not (
                v.lane_index == ego.lane_index and ego.lane.local_coordinates(v.position)[0] > s_ego
            )
        ]


class _TrafficRoadMixin(_EnvHost):
    """Build the environment's road as a :class:`TrafficRoad` (vectorised, same rules)."""

    road: Road  # highway-env's, replaced by a TrafficRoad once built

    def _make_road(self) -> None:
        super()._make_road()
        self.road = traffic_road(self.road)

    def _create_road(self) -> None:
        super()._create_road()
        self.road = traffic_road(self.road)


class MergeScenario(_DeferredReset, _TrafficRoadMixin, MergeEnv):
    """``merge-v0`` with the ego on the ramp and both highway lanes filled."""

    def _make_vehicles(self) -> None:
        road, rng = self.road, self.np_random
        density = self.config["racbf_density"]
        ramp = road.network.get_lane(("j", "k", 0))
        s_ego = rng.uniform(100.0, 130.0)
        ego = self.action_type.vehicle_class(
            road,
            ramp.position(s_ego, 0.0),
            heading=ramp.heading_at(s_ego),
            speed=rng.uniform(18.0, 22.0),
        )
        road.vehicles.append(ego)
        self.vehicle = ego
        other = utils.class_from_path(self.config["other_vehicles_type"])
        for lane_id in (0, 1):
            x = rng.uniform(0.0, 15.0)
            while x < 300.0:
                edge, s = (("a", "b"), x) if x < 230.0 else (("b", "c"), x - 230.0)
                lane = road.network.get_lane((*edge, lane_id))
                v = other(
                    road,
                    lane.position(s, 0.0),
                    heading=lane.heading_at(s),
                    speed=rng.uniform(18.0, 22.0),
                )
                v.randomize_behavior()
                road.vehicles.append(v)
                x += rng.uniform(25.0, 40.0) / density


class RoundaboutScenario(_DeferredReset, RoundaboutEnv):
    """``roundabout-v0`` with extra circulating and entering cars and a random ego exit."""

    road: Road  # highway-env's, replaced by a TrafficRoad once built

    RING = (
        ("se", "ex"),
        ("ex", "ee"),
        ("ee", "nx"),
        ("nx", "ne"),
        ("ne", "wx"),
        ("wx", "we"),
        ("we", "sx"),
        ("sx", "se"),
    )
    ENTRIES = (("eer", "ees"), ("ner", "nes"), ("wer", "wes"))
    EXITS = ("exr", "nxr", "wxr")

    def _make_road(self) -> None:
        """highway-env's roundabout, where circulating traffic has the right of way."""
        super()._make_road()
        ring = set(self.RING)
        for (start, end, _), lane in self.road.network.lanes_dict().items():
            lane.priority = 1 if (start, end) in ring else 0
        self.road = traffic_road(self.road, PriorityRoad)

    def _make_vehicles(self) -> None:
        super()._make_vehicles()
        rng, road = self.np_random, self.road
        other = utils.class_from_path(self.config["other_vehicles_type"])
        count = round(4 * self.config["racbf_density"])
        placed = 0
        for _ in range(20 * count):
            if placed >= count:
                break
            edge = (
                self.RING[rng.integers(len(self.RING))]
                if rng.uniform() < 0.6
                else self.ENTRIES[rng.integers(len(self.ENTRIES))]
            )
            lane_id = int(rng.integers(len(road.network.graph[edge[0]][edge[1]])))
            lane = road.network.get_lane((*edge, lane_id))
            s = rng.uniform(0.0, lane.length if edge in self.RING else 60.0)
            if edge in self.ENTRIES:
                s = lane.length - s
            v = other.make_on_lane(road, (*edge, lane_id), s, speed=rng.uniform(8.0, 14.0))
            gaps = [np.linalg.norm(v.position - w.position) for w in road.vehicles]
            if min(gaps) < 12.0 or np.linalg.norm(v.position - self.vehicle.position) < 25.0:
                continue
            v.plan_route_to(self.EXITS[rng.integers(len(self.EXITS))])
            v.randomize_behavior()
            road.vehicles.append(v)
            placed += 1
        self.ego_destination = self.EXITS[rng.integers(len(self.EXITS))]


class HighwayScenario(_DeferredReset, _TrafficRoadMixin, HighwayEnv):
    """``highway-v0``: the ego behind a slower car, which it overtakes on an adjacent lane
    where faster cars come from behind.

    Attributes set at reset: ``ego_target_lane`` (lane index to change to) and
    ``ego_change_at`` (arc length where the change begins, m).
    """

    def _create_vehicles(self) -> None:
        super()._create_vehicles()
        ego, rng = self.vehicle, self.np_random
        lane = ego.lane
        s_ego = lane.local_coordinates(ego.position)[0]
        ahead = [
            v
            for v in self.road.vehicles
            if v is not ego
            and v.lane_index == ego.lane_index
            and lane.local_coordinates(v.position)[0] > s_ego
        ]
        if ahead:
            slow = min(ahead, key=lambda v: lane.local_coordinates(v.position)[0])
            slow.target_speed = rng.uniform(14.0, 19.0)
            slow.speed = min(slow.speed, slow.target_speed + 2.0)
        sides = self.road.network.side_lanes(ego.lane_index)
        self.ego_target_lane = sides[int(rng.integers(len(sides)))]
        self.ego_change_at = s_ego + rng.uniform(5.0, 25.0)
        other = utils.class_from_path(self.config["other_vehicles_type"])
        target = self.road.network.get_lane(self.ego_target_lane)
        behind = s_ego - rng.uniform(5.0, 20.0)
        for _ in range(round(2 * self.config["racbf_density"])):
            speed = rng.uniform(27.0, 32.0)
            v = other(self.road, target.position(behind, 0.0), target.heading_at(behind), speed)
            v.target_speed = speed
            v.randomize_behavior()
            self.road.vehicles.append(v)
            behind -= rng.uniform(25.0, 45.0)


_ENVS = {
    "intersection": IntersectionScenario,
    "merge": MergeScenario,
    "roundabout": RoundaboutScenario,
    "highway": HighwayScenario,
}


def env_config(spec: ScenarioSpec) -> dict:
    """highway-env config: one simulation step per control step, nothing rendered."""
    hz = round(1.0 / spec.dt)
    driver = IntersectionDriver if spec.kind == "intersection" else HumanDriver
    config = {
        "other_vehicles_type": f"{driver.__module__}.{driver.__qualname__}",
        "simulation_frequency": hz,
        "policy_frequency": hz,
        "duration": spec.duration_s,
        "offscreen_rendering": True,
        "render_agent": False,
        "show_trajectories": False,
        "racbf_density": spec.density,
    }
    if spec.kind == "intersection":
        config.update(
            initial_vehicle_count=round(16 * spec.density), spawn_probability=0.8, destination=None
        )
    elif spec.kind == "highway":
        config.update(
            lanes_count=3,
            vehicles_count=round(14 * spec.density),
            vehicles_density=1.5,
            ego_spacing=1.5,
        )
    return config


def make_env(spec: ScenarioSpec) -> AbstractEnv:
    """The reset highway-env environment of ``spec`` (its ego still highway-env's vehicle)."""
    env = _ENVS[spec.kind](config=env_config(spec))
    env.reset(seed=spec.seed)
    return env


def ego_route(env: AbstractEnv, kind: str) -> Route:
    """The ego's planned route in a reset environment (its lane, then its destination)."""
    ego, network = env.vehicle, env.road.network
    s_ego = float(ego.lane.local_coordinates(ego.position)[0])
    start = max(0.0, s_ego - 5.0)
    if kind == "merge":
        return merge_route(network, start)
    if kind == "highway":
        return overtake_route(
            network, ego.lane_index, env.ego_target_lane, start, env.ego_change_at
        )
    if kind == "roundabout":
        ego.plan_route_to(env.ego_destination)
    if kind in ("intersection", "roundabout") and ego.route:
        return route_from_lanes(network, list(ego.route), start)
    return route_from_lanes(network, [ego.lane_index], start)


def _map_window(env: AbstractEnv) -> np.ndarray:
    xy = np.array([v.position for v in env.road.vehicles])
    return np.concatenate([xy.min(0) - MAP_MARGIN_M, xy.max(0) + MAP_MARGIN_M])


@dataclass
class World:
    """A scenario ready to roll out.

    Attributes:
        scenario_id, kind: names (kind ``"log"`` for logged scenes).
        dt: step, s; num_steps: steps to simulate.
        traffic: :class:`HighwayTraffic` or :class:`LogTraffic`.
        ego_state: ``[4]`` initial (x, y, v, θ); ego_extent: ``[2]``.
        route: the ego's planned route; map: scene map (None if the log has none).
        start_time: scene time of step 0, s.
    """

    scenario_id: str
    kind: str
    dt: float
    num_steps: int
    traffic: HighwayTraffic | LogTraffic
    ego_state: np.ndarray
    ego_extent: np.ndarray
    route: Route
    map: SceneMap | None
    start_time: float = 0.0


def sim_world(spec: ScenarioSpec) -> World:
    """Closed-loop world of a highway-env scenario; the ego becomes a :class:`UnicycleEgo`."""
    env = make_env(spec)
    placeholder = env.vehicle
    route = ego_route(env, spec.kind)
    state = np.array([*placeholder.position, placeholder.speed, placeholder.heading], dtype=float)
    limit = float(np.interp(0.0, route.arc_length, route.speed_limits))
    ego = UnicycleEgo(env.road, state, route, target_speed=limit)
    vehicles = env.road.vehicles
    vehicles[vehicles.index(placeholder)] = ego
    env.controlled_vehicles = [ego]
    spawn = spec.kind == "intersection"
    traffic = HighwayTraffic(
        env,
        spec.dt,
        ego=ego,
        spawn_every=round(1 / spec.dt) * spawn,
        spawn_probability=env.config.get("spawn_probability", 0.0),
    )
    return World(
        spec.scenario_id,
        spec.kind,
        spec.dt,
        spec.num_steps,
        traffic,
        state,
        EGO_EXTENT.copy(),
        route,
        scene_map_from_road(env.road.network, _map_window(env)),
    )


def human_world(spec: ScenarioSpec) -> tuple[HighwayTraffic, SceneMap]:
    """Demonstration traffic: the ego is one more highway-env IDM/MOBIL driver, id ``"ego"``."""
    env = make_env(spec)
    placeholder = env.vehicle
    if spec.kind == "roundabout":
        placeholder.plan_route_to(env.ego_destination)
    human = utils.class_from_path(env.config["other_vehicles_type"]).create_from(placeholder)
    human.route = placeholder.route or [placeholder.lane_index]
    human.target_speed = placeholder.lane.speed_limit or human.target_speed
    human.randomize_behavior()
    vehicles = env.road.vehicles
    vehicles[vehicles.index(placeholder)] = human
    env.controlled_vehicles = [human]
    spawn = spec.kind == "intersection"
    traffic = HighwayTraffic(
        env,
        spec.dt,
        human_ego=human,
        spawn_every=round(1 / spec.dt) * spawn,
        spawn_probability=env.config.get("spawn_probability", 0.0),
    )
    return traffic, scene_map_from_road(env.road.network, _map_window(env))


def log_world(
    scene: Scene,
    others: str = "idm",
    ego_id: str = "ego",
    duration_s: float = 10.0,
    dt: float = 0.1,
    speed_limit: float | None = None,
) -> World:
    """Closed-loop world of a logged scene: the ego starts from its logged state.

    The ego's route is its logged path (extended straight beyond the log); its speed limit is
    ``speed_limit`` or its highest logged speed (at least 3 m/s). The others replay the log or
    follow their logged paths with IDM (``others``). The scene's clock may start anywhere (a
    window of a longer recording): the rollout starts at the ego's first logged time and lasts
    ``duration_s`` or until the ego's last logged time, whichever comes first (an ego that
    leaves the recorded area early would otherwise drive on past the map's end).
    """
    if ego_id not in scene.agent_ids:
        raise ValueError(f"scene {scene.scene_id} has no agent {ego_id!r}")
    e = scene.agent_ids.index(ego_id)
    valid = np.flatnonzero(scene.valid[e])
    if len(valid) == 0:
        raise ValueError(f"scene {scene.scene_id}: agent {ego_id!r} is never valid")
    first = int(valid[0])
    start = float(scene.timestamps[first])
    state = scene.states[e, first].astype(float)
    path = resample_path(scene.states[e, valid, :2])
    if len(path) < 2 or np.linalg.norm(path[-1] - path[0]) < 1.0:
        path = state[:2] + np.outer([0.0, 1.0], [np.cos(state[3]), np.sin(state[3])])
    limit = speed_limit or max(float(np.abs(scene.states[e, valid, 2]).max()), 3.0)
    route = finish_route(path, np.full(len(path), limit))
    span = float(scene.timestamps[valid[-1]]) - start
    steps = max(1, int(np.floor(min(duration_s, span) / dt + 1e-9)))
    traffic = LogTraffic(scene, e, others, dt, start)
    traffic.ego_state = state.copy()  # so the IDM drivers see the ego from the first step on
    return World(
        scene.scene_id,
        "log",
        dt,
        steps,
        traffic,
        state,
        scene.extents[e].astype(float),
        route,
        scene.map,
        start,
    )


def build_world(
    scenario: ScenarioSpec | Scene,
    *,
    others: str = "idm",
    ego_id: str = "ego",
    duration_s: float = 10.0,
    dt: float = 0.1,
    speed_limit: float | None = None,
) -> World:
    """:func:`sim_world` for a spec, :func:`log_world` for a logged scene."""
    if isinstance(scenario, ScenarioSpec):
        return sim_world(scenario)
    return log_world(scenario, others, ego_id, duration_s, dt, speed_limit)
