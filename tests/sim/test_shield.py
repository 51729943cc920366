"""racbf.sim.ShieldWrapper on real highway-env envs: highway-env's own bicycle model for the
conversions, a stopped car ahead that full throttle hits and the shield stops before, the
frequency rule and the info it reports."""

from __future__ import annotations

import math

import gymnasium
import highway_env  # noqa: F401 - registers the envs
import numpy as np
import pytest
from highway_env.envs.common.action import ContinuousAction
from highway_env.vehicle.kinematics import Vehicle

import racbf
from racbf.sim import ShieldWrapper
from racbf.sim.shield import action_to_input, input_to_action


def make(**config):
    base = {
        "action": {"type": "ContinuousAction"},
        "policy_frequency": 10,
        "vehicles_count": 0,
        "duration": 8,
        "lanes_count": 3,
    }
    return gymnasium.make("highway-v0", config={**base, **config})


@pytest.mark.parametrize("action", [(0.4, 0.3), (-0.7, -0.05), (1.0, 0.0)])
def test_the_conversion_is_highway_envs_bicycle(action):
    """ω of the conversion is the heading rate of highway-env's own Vehicle.step, and the
    inverse gives the action back."""
    env = make()
    env.reset(seed=0)
    action_type = env.unwrapped.action_type
    car = Vehicle(env.unwrapped.road, [0.0, 0.0], heading=0.2, speed=12.0)
    u, steering = action_to_input(np.array(action), car.speed, action_type, car.LENGTH)
    car.act(action_type.get_action(np.array(action)))
    dt = 1e-4
    before = car.heading
    car.step(dt)
    assert u[1] == pytest.approx((car.heading - before) / dt, rel=1e-9, abs=1e-9)
    assert u[0] == pytest.approx(car.action["acceleration"])
    assert steering == pytest.approx(car.action["steering"])
    back = input_to_action(u, 12.0, 0.0, action_type, car.LENGTH)
    np.testing.assert_allclose(back, action, atol=1e-12)


def roadblock(env, gap: float) -> list[Vehicle]:
    """A car standing ``gap`` m ahead of the ego in every lane (kinematic Vehicles without
    action: they stay), the one in the ego's lane first."""
    ego = env.unwrapped.vehicle
    network = env.unwrapped.road.network
    road_from, road_to, own = ego.lane_index
    lanes = [own] + [k for k in range(len(network.graph[road_from][road_to])) if k != own]
    s, _ = network.get_lane(ego.lane_index).local_coordinates(ego.position)
    cars = []
    for k in lanes:
        lane = network.get_lane((road_from, road_to, k))
        car = Vehicle(
            env.unwrapped.road, lane.position(s + gap, 0.0), lane.heading_at(s + gap), 0.0
        )
        env.unwrapped.road.vehicles.append(car)
        cars.append(car)
    return cars


def run_full_throttle(env, steps: int) -> tuple[bool, list[dict]]:
    infos = []
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
        infos.append(info)
        if terminated or truncated:
            break
    return bool(infos[-1]["crashed"]), infos


def start(env, speed: float, gap: float) -> list[Vehicle]:
    env.reset(seed=1)
    env.unwrapped.vehicle.speed = speed
    return roadblock(env, gap)


def test_the_shield_stops_full_throttle_before_a_roadblock():
    """Cars stand across every lane 40 m ahead of the ego at 10 m/s: full throttle hits
    them; shielded (worst case, highway-env's ±5 m/s²) it stops behind them.

    (From 25 m/s the pairwise barrier's 1 s idle backup notices the block too late for
    −5 m/s² brakes: ḣ ≥ −αh needs a ≤ (αh − v)/T, so h must exceed (v − 5 T)/α = 40 m.)"""
    plain = make()
    start(plain, 10.0, 40.0)
    crashed, _ = run_full_throttle(plain, 80)
    assert crashed

    env = ShieldWrapper(make(), racbf.SafetyFilter(mode="worst_case"))
    cars = start(env, 10.0, 40.0)
    car = cars[0]
    crashed, infos = run_full_throttle(env, 80)
    ego = env.unwrapped.vehicle
    assert len(infos) == 80 and not crashed and abs(ego.speed) < 0.5
    assert min(np.hypot(*(ego.position - c.position)) for c in cars) > ego.LENGTH
    last = infos[-1]["racbf"]
    assert set(last) == {"u_des", "u", "slack", "intervened", "gamma"}
    assert last["u_des"][0] == pytest.approx(5.0)  # full throttle: 5 m/s²
    assert any(i["racbf"]["intervened"] for i in infos)
    assert set(last["gamma"]) == {id(c) for c in cars} and last["gamma"][id(car)] == 0.0
    # the filter never asked for more braking than the action can give (−5 m/s²)
    assert min(i["racbf"]["u"][0] for i in infos) >= -5.0 - 1e-9


def test_the_applied_action_is_the_filtered_input():
    env = ShieldWrapper(make(), racbf.SafetyFilter())
    env.reset(seed=2)
    roadblock(env, 30.0)
    speed = env.unwrapped.vehicle.speed
    _, _, _, _, info = env.step(np.array([1.0, 0.0]))
    applied = env.unwrapped.vehicle.action
    u = info["racbf"]["u"]
    assert applied["acceleration"] == pytest.approx(u[0])
    beta = math.atan(0.5 * math.tan(applied["steering"]))
    assert speed * math.sin(beta) / (0.5 * Vehicle.LENGTH) == pytest.approx(u[1], abs=1e-9)


def test_a_policy_frequency_below_10_hz_is_refused():
    with pytest.raises(ValueError, match="policy_frequency 5 Hz is too low .* at least 10 Hz"):
        ShieldWrapper(make(policy_frequency=5))
    ShieldWrapper(make(policy_frequency=10))  # the paper's rate works
    with pytest.raises(ValueError, match="ContinuousAction"):
        ShieldWrapper(make(action={"type": "DiscreteMetaAction"}))
    with pytest.raises(ValueError, match="simulation_frequency 5 Hz is below"):
        ShieldWrapper(make(simulation_frequency=5))


def test_a_bad_action_is_one_clear_error():
    env = ShieldWrapper(make())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be 2 finite numbers"):
        env.step(np.array([math.nan, 0.0]))
    assert isinstance(env.unwrapped.action_type, ContinuousAction)


# merge-v0 and roundabout-v0 (highway-env 1.12) cannot even be made with a continuous action:
# their rewards test `action in [0, 2]`, which fails on an array, shielded or not
@pytest.mark.parametrize("name", ["intersection-v1"])
def test_other_highway_envs_are_shielded(name):
    """Shielded steps on crossing roads: every input within the action's box, the road's
    edges found."""
    config = {
        "action": {"type": "ContinuousAction", "lateral": True, "longitudinal": True},
        "policy_frequency": 10,
    }
    env = ShieldWrapper(gymnasium.make(name, config=config), racbf.SafetyFilter(mode="worst_case"))
    env.reset(seed=0)
    for _ in range(5):
        _, _, terminated, truncated, info = env.step(np.array([0.5, 0.0]))
        u = info["racbf"]["u"]
        assert -5.0 - 1e-9 <= u[0] <= 5.0 + 1e-9 and np.isfinite(u).all()
        if terminated or truncated:
            break
    assert len(env.road().segments) > 0
