"""Closed-loop rollouts: determinism, the unicycle ego, observations, collisions, log scenes."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.agents.base import PolicyOutput
from racbf.agents.nominal import NominalPolicyFactory, follow_nominal
from racbf.data.scene import Scene
from racbf.sim.rollout import EGO_ID, RolloutConfig, rollout
from racbf.sim.scenarios import ScenarioSpec, make_scenario_set


def brake_to_stop(obs):
    """Brakes as hard as allowed, down to standstill (no reversing)."""
    return PolicyOutput(np.array([max(-9.0, -obs.ego_state[2] / obs.dt), 0.0]))


def test_same_seed_same_rollout():
    spec = ScenarioSpec("intersection", 20, duration_s=4.0)
    a, b = rollout(spec, follow_nominal), rollout(spec, follow_nominal)
    np.testing.assert_array_equal(a.ego_states, b.ego_states)
    assert a.scene.agent_ids == b.scene.agent_ids
    np.testing.assert_array_equal(a.scene.states, b.scene.states)
    other = rollout(ScenarioSpec("intersection", 22, duration_s=4.0), follow_nominal)
    assert not np.array_equal(other.scene.states[0], a.scene.states[0])


def test_ego_follows_the_unicycle_model_and_is_recorded():
    spec = ScenarioSpec("highway", 4, duration_s=2.0)
    r = rollout(
        spec, lambda obs: PolicyOutput(np.zeros(2))
    )  # coast: straight line at constant speed
    x0, y0, v0, th0 = r.ego_states[0]
    k = np.arange(len(r.times))
    expected = np.column_stack(
        [
            x0 + v0 * 0.1 * k * np.cos(th0),
            y0 + v0 * 0.1 * k * np.sin(th0),
            np.full(len(k), v0),
            np.full(len(k), th0),
        ]
    )
    np.testing.assert_allclose(r.ego_states, expected, atol=1e-9)
    assert r.times.shape == (21,) and r.ego_inputs.shape == (20, 2)
    ego = r.scene.agent_ids.index(EGO_ID)
    np.testing.assert_array_equal(r.scene.states[ego], r.ego_states)
    np.testing.assert_array_equal(r.scene.inputs[ego, :20], r.ego_inputs)
    assert r.scene.valid[ego].all() and r.scene.num_steps == 21
    assert r.scene.map is not None and r.has_map


def test_observation_and_policy_output():
    seen = []

    def controller(obs):
        seen.append(obs)
        return PolicyOutput(obs.desired_input + np.array([0.5, 0.0]), slack=0.25)

    r = rollout(
        ScenarioSpec("merge", 8, duration_s=1.0),
        controller,
        config=RolloutConfig(neighbour_radius=40.0),
    )
    np.testing.assert_allclose(r.intervention, 0.5)
    np.testing.assert_allclose(r.slack, 0.25)
    np.testing.assert_allclose(r.ego_inputs - r.desired_inputs, [[0.5, 0.0]] * 10, atol=1e-12)
    obs = seen[4]
    assert obs.step == 4 and obs.time == pytest.approx(0.4) and obs.dt == 0.1
    hist = obs.scene
    assert hist.num_steps == 5 and hist.agent_ids[0] == EGO_ID
    np.testing.assert_array_equal(hist.states[0, -1], obs.ego_state)
    d = np.linalg.norm(obs.neighbour_states[:, :2] - obs.ego_state[:2], axis=1)
    assert np.all(d <= 40.0) and np.all(np.diff(d) >= 0)
    for n, state in zip(obs.neighbour_ids, obs.neighbour_states, strict=True):
        np.testing.assert_array_equal(hist.states[hist.agent_ids.index(n), -1], state)
    assert obs.neighbour_extents.shape == (len(obs.neighbour_ids), 2)
    assert r.outputs[4].slack == 0.25 and len(r.outputs) == 10
    with pytest.raises(ValueError, match="finite input"):
        rollout(
            ScenarioSpec("merge", 8, duration_s=0.3),
            lambda o: PolicyOutput(np.array([np.nan, 0.0])),
        )
    with pytest.raises(TypeError, match="PolicyOutput"):  # no guessing "u or (u, info)"
        rollout(ScenarioSpec("merge", 8, duration_s=0.3), lambda o: np.zeros(2))


def test_nominal_collides_and_hard_braking_far_less():
    specs = [ScenarioSpec(s.kind, s.seed, duration_s=5.0) for s in make_scenario_set(4, 0)]
    nominal = [rollout(s, NominalPolicyFactory()()) for s in specs]
    braking = [rollout(s, brake_to_stop) for s in specs]
    hits = sum(r.collided for r in nominal)
    assert hits >= 2
    assert sum(r.collided for r in braking) <= hits // 2
    for r in nominal:
        if r.collided:
            k = round(r.collision_time / r.dt)
            assert r.collision_with in r.scene.agent_ids and 0 < k < len(r.times)


def _toy_log() -> Scene:
    """Ego at 10 m/s; a car 30 m behind logged at 15 m/s straight through the ego; a walker."""
    t = np.arange(101) * 0.1
    zero = np.zeros_like(t)
    ego = np.column_stack([10 * t, zero, zero + 10, zero])
    car = np.column_stack([-30 + 15 * t, zero, zero + 15, zero])
    walker = np.column_stack([zero + 20, zero + 5, zero, zero])
    return Scene(
        "toy",
        0.1,
        t,
        ["ego", "car", "walker"],
        ["vehicle", "vehicle", "pedestrian"],
        np.array([[4.5, 2.0], [4.5, 2.0], [0.5, 0.5]]),
        np.stack([ego, car, walker]),
        np.zeros((3, 101, 2)),
        np.ones((3, 101), bool),
    )


def test_log_scene_replay_versus_reactive_idm():
    scene = _toy_log()
    replay = rollout(scene, brake_to_stop, others="replay")
    car = replay.scene.agent_ids.index("car")
    np.testing.assert_allclose(replay.scene.states[car], scene.states[1], atol=1e-9)
    assert replay.collided and replay.collision_with == "car"
    assert not replay.has_map
    k = round(replay.collision_time / 0.1)
    stopped = rollout(
        scene, brake_to_stop, others="replay", config=RolloutConfig(stop_on_collision=True)
    )
    assert stopped.collision_time == replay.collision_time and len(stopped.times) == k + 1
    assert len(stopped.ego_inputs) == k and stopped.scene.num_steps == k + 1
    reactive = rollout(scene, brake_to_stop, others="idm")
    car_states = reactive.scene.states[reactive.scene.agent_ids.index("car")]
    assert not reactive.collided
    gap = reactive.ego_states[-1, 0] - car_states[-1, 0] - 4.5
    assert car_states[-1, 2] < 0.1 and 0.0 < gap < 5.0  # stopped behind the stopped ego
    walker = reactive.scene.agent_ids.index("walker")
    np.testing.assert_allclose(reactive.scene.states[walker], scene.states[2])
    with pytest.raises(ValueError):
        rollout(scene, brake_to_stop, others="teleport")


def test_log_scene_with_another_agent_as_ego():
    scene = _toy_log()
    r = rollout(scene, brake_to_stop, others="replay", ego_id="car")
    ids = r.scene.agent_ids
    assert ids[0] == EGO_ID and "log-ego" in ids and "car" not in ids
    np.testing.assert_allclose(r.ego_states[0], scene.states[1, 0])
    np.testing.assert_allclose(r.scene.states[ids.index("log-ego")], scene.states[0], atol=1e-9)
