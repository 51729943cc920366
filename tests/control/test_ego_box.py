"""The filtered ego brakes to a stop and does not reverse (:class:`racbf.agents.filtered.FilteredEgo`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from racbf.agents.base import PolicyOutput
from racbf.agents.filtered import FilteredEgo
from racbf.constraints import InputBounds
from racbf.control import FilterConfig, SafetyFilter
from racbf.control.road import RoadConfig
from racbf.dynamics import brake_floor
from racbf.sim.rollout import rollout
from racbf.sim.scenarios import ScenarioSpec

F64 = torch.float64


@pytest.fixture(scope="module")
def observation():
    """A real first observation of a simulated scene (its route, scene history, dt)."""
    seen = []

    def capture(obs):
        seen.append(obs)
        return PolicyOutput(np.zeros(2))

    rollout(ScenarioSpec("highway", 4, duration_s=0.1), capture)
    return seen[0]


def head_on(obs, speed):
    """The ego at ``speed`` with a car 14 m ahead coming at it at 10 m/s, u_des coasting."""
    x, y, _, th = obs.ego_state
    ahead = np.array([[x + 14.0 * np.cos(th), y + 14.0 * np.sin(th), 10.0, th + np.pi]])
    return replace(
        obs,
        ego_state=np.array([x, y, speed, th]),
        neighbour_ids=("oncoming",),
        neighbour_states=ahead,
        neighbour_extents=np.array([[4.5, 1.8]]),
        desired_input=np.zeros(2),
    )


def solve(config, obs, bounds):
    """The filter's QP with an explicit box, by Clarabel (independent of the fast solver)."""
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=float), dtype=F64).unsqueeze(0)
    out = SafetyFilter(replace(config, bounds=bounds, solver="clarabel"))(
        t(obs.ego_state),
        t(obs.ego_extent),
        t(obs.neighbour_states),
        t(obs.neighbour_extents),
        torch.ones(1, 1, dtype=torch.bool),
        t(obs.desired_input),
    )
    return out.u[0].numpy()


@pytest.mark.parametrize("speed", [0.3, 0.0])
def test_the_worst_case_brakes_to_a_stop_instead_of_backing_away(observation, speed):
    config = FilterConfig(mode="worst_case", road=RoadConfig(enabled=False))
    obs = head_on(observation, speed)
    box = config.bounds
    unfloored = solve(config, obs, box)
    assert unfloored[0] < -speed / obs.dt - 1.0  # the plain QP backs away from the oncoming car
    floor = brake_floor(speed, obs.dt)
    assert floor == pytest.approx(-speed / obs.dt)
    u = FilteredEgo(config)(obs).u
    assert u[0] >= floor - 1e-9
    expected = solve(config, obs, InputBounds(accel=(floor, box.accel[1]), yaw_rate=box.yaw_rate))
    np.testing.assert_allclose(u, expected, atol=1e-4)


def test_above_the_floor_the_box_is_the_filters_own(observation):
    config = FilterConfig(mode="worst_case", road=RoadConfig(enabled=False))
    obs = head_on(observation, 3.0)  # -v/dt = -30 m/s², far below a_min = -9
    u = FilteredEgo(config)(obs).u
    np.testing.assert_allclose(u, solve(config, obs, config.bounds), atol=1e-4)
    assert u[0] == pytest.approx(config.bounds.accel[0], abs=1e-6)


def test_a_car_rolling_backwards_may_slow_but_not_speed_up_backwards():
    assert brake_floor(-2.0, 0.1) == 0.0
    assert brake_floor(4.0, 0.5) == pytest.approx(-8.0)
