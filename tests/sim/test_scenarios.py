"""Scenario sets, maps and the highway-env adapters (checked against highway-env itself)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from highway_env.road.road import Road, RoadNetwork

from racbf.geometry import box_corners_np as box_corners
from racbf.sim.agents import HumanDriver
from racbf.sim.metrics import drivable_area
from racbf.sim.roads import TrafficRoad
from racbf.sim.scenarios import KINDS, ScenarioSpec, build_world, make_env, make_scenario_set


def test_scenario_sets_are_fixed_by_seed_and_cycle_kinds():
    a, b = make_scenario_set(9, 4), make_scenario_set(9, 4)
    assert a == b
    assert [s.kind for s in a] == [KINDS[i % 4] for i in range(9)]
    assert all(s.seed % 2 == 0 for s in a)
    demos = make_scenario_set(9, 4, purpose="demonstration")
    assert all(s.seed % 2 == 1 for s in demos)
    assert make_scenario_set(9, 5) != a
    assert all(s.num_steps == 100 and s.dt == 0.1 for s in a)
    with pytest.raises(ValueError):
        ScenarioSpec("parking", 0)


@pytest.mark.parametrize("kind", KINDS)
def test_world_map_route_and_start(kind):
    world = build_world(ScenarioSpec(kind, 10))
    area = drivable_area(world.map)
    # every lane centre lies on the drivable area, and so does the ego at its start
    for lane in world.map.lanes:
        assert area.covers(shapely.LineString(lane.centerline))
    assert area.covers(shapely.Polygon(box_corners(world.ego_state, world.ego_extent)))
    s, lateral, _ = world.route.project(world.ego_state[None, :2])
    assert abs(lateral[0]) < 0.5 and s[0] < 10.0
    assert world.route.length > 300.0
    assert world.map.crossings == []
    agents = world.traffic.agents()
    assert len(set(agents.ids)) == len(agents.ids) >= 3


def _stock_copy(env):
    """The same environment state on highway-env's own Road and RoadNetwork."""
    ours = env.road
    net = RoadNetwork()
    net.graph = ours.network.graph
    road = Road(net, ours.vehicles, ours.objects, ours.np_random)
    for v in road.vehicles + road.objects:
        v.road = road
    env.road = road
    return env


@pytest.mark.parametrize("kind", ["merge", "highway"])
def test_traffic_road_moves_exactly_like_highway_env(kind):
    spec = ScenarioSpec(kind, 6)
    ours, stock = make_env(spec), _stock_copy(make_env(spec))
    assert isinstance(ours.road, TrafficRoad) and type(stock.road) is Road
    for _ in range(60):
        for env in (ours, stock):
            env.road.act()
            env.road.step(spec.dt)
        a = np.array([[*v.position, v.speed, v.heading] for v in ours.road.vehicles])
        b = np.array([[*v.position, v.speed, v.heading] for v in stock.road.vehicles])
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
        assert [v.lane_index for v in ours.road.vehicles] == [
            v.lane_index for v in stock.road.vehicles
        ]


@pytest.mark.parametrize("kind", ["roundabout", "intersection", "merge"])
def test_closest_lane_and_neighbours_match_highway_env(kind):
    env = make_env(ScenarioSpec(kind, 8))
    road = env.road
    stock_net = RoadNetwork()
    stock_net.graph = road.network.graph
    rng = np.random.default_rng(0)
    xy = np.array([v.position for v in road.vehicles])
    points = np.vstack([xy + rng.normal(0, 3, xy.shape), rng.uniform(-150, 150, (40, 2))])
    for p in points:
        h = rng.uniform(-np.pi, np.pi)
        assert road.network.get_closest_lane_index(p, h) == stock_net.get_closest_lane_index(p, h)
        assert road.network.get_closest_lane_index(p) == stock_net.get_closest_lane_index(p)
    for v in road.vehicles:
        for lane_index in [v.lane_index, *road.network.side_lanes(v.lane_index)]:
            assert road.neighbour_vehicles(v, lane_index) == Road.neighbour_vehicles(
                road, v, lane_index
            )


def test_human_driver_neither_reverses_nor_rocks_when_told_to_stop():
    env = make_env(ScenarioSpec("highway", 2))
    driver = next(v for v in env.road.vehicles if isinstance(v, HumanDriver))
    driver.target_speed = 0.0
    speeds = []
    for _ in range(80):
        env.road.act()
        env.road.step(0.1)
        speeds.append(driver.speed)
    assert min(speeds) >= 0.0
    assert speeds[-1] == 0.0 and max(speeds[-20:]) == 0.0


def test_highway_env_drivers_see_the_ego():
    world = build_world(ScenarioSpec("highway", 12))
    env = world.traffic.env
    ego = world.traffic.ego
    lane = ego.lane
    s = lane.local_coordinates(ego.position)[0]
    follower = HumanDriver(
        env.road, lane.position(s - 20.0, 0.0), lane.heading_at(s - 20.0), speed=25.0
    )
    env.road.vehicles.append(follower)
    front, _ = env.road.neighbour_vehicles(follower)
    assert front is ego
