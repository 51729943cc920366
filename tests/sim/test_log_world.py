"""Logged windows as closed-loop worlds: a clock that does not start at 0, an ego observed in
only part of the window, reactive drivers present from the first step."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.agents.base import PolicyOutput
from racbf.data.scene import Scene
from racbf.sim.rollout import rollout
from racbf.sim.scenarios import log_world

T0 = 5.0  # the window starts 5 s into its recording


def coast(obs):
    return PolicyOutput(np.zeros(2))


def window(ego_valid: slice = slice(None)) -> Scene:
    """Ego at 10 m/s; a car 40 m ahead at 8 m/s; times 5.0 … 15.0 s."""
    t = T0 + np.arange(101) * 0.1
    zero = np.zeros_like(t)
    ego = np.column_stack([10 * (t - T0), zero, zero + 10, zero])
    car = np.column_stack([40 + 8 * (t - T0), zero, zero + 8, zero])
    valid = np.ones((2, 101), bool)
    valid[0] = False
    valid[0, ego_valid] = True
    return Scene(
        "rec@5",
        0.1,
        t,
        ["ego", "car"],
        ["vehicle", "vehicle"],
        np.array([[4.5, 2.0], [4.5, 2.0]]),
        np.stack([ego, car]),
        np.zeros((2, 101, 2)),
        valid,
    )


@pytest.mark.parametrize("others", ["replay", "idm"])
def test_every_agent_is_there_from_the_first_step_of_a_late_window(others):
    r = rollout(window(), coast, others=others)
    car = r.scene.agent_ids.index("car")
    assert r.scene.valid[car, 0]
    np.testing.assert_allclose(r.scene.states[car, 0], [40.0, 0.0, 8.0, 0.0], atol=1e-9)
    assert len(r.times) == 101  # 10 s of the window
    if others == "replay":  # at the logged place at every step
        np.testing.assert_allclose(r.scene.states[car, :, 0], 40 + 8 * r.times, atol=1e-9)


def test_ego_observed_late_and_leaving_early_bounds_the_rollout():
    world = log_world(window(slice(20, 71)))  # ego logged from 7.0 s to 12.0 s
    assert world.start_time == pytest.approx(T0 + 2.0)
    assert world.num_steps == 50
    np.testing.assert_allclose(world.ego_state, [20.0, 0.0, 10.0, 0.0])
    car = world.traffic.agents()
    np.testing.assert_allclose(car.states[0, 0], 40 + 8 * 2.0)  # the car at 7.0 s
    r = rollout(window(slice(20, 71)), coast, others="replay")
    assert len(r.times) == 51
    assert r.ego_states[-1, 0] == pytest.approx(20.0 + 10 * 5.0)
