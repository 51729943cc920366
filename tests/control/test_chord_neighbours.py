"""Chord neighbours (:mod:`racbf.agents.prediction`): a turning car's arc, predicted straight."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from racbf.agents.filtered import FilteredEgo
from racbf.agents.prediction import chord_neighbours, with_chord_neighbours, yaw_rates
from racbf.data.scene import Scene
from racbf.pipelines.evaluate import DT, HORIZON_S, EvaluationConfig
from racbf.sim.rollout import RolloutConfig, rollout
from racbf.sim.scenarios import make_scenario_set


def arc(x0, y0, v, theta, omega, tau):
    """Positions ``[K, 2]`` of a car held at speed v and yaw rate ω (closed form)."""
    th = theta + omega * tau
    return np.stack(
        (
            x0 + v / omega * (np.sin(th) - math.sin(theta)),
            y0 - v / omega * (np.cos(th) - math.cos(theta)),
        ),
        -1,
    )


def circling_scene(omega, theta0, steps=6, dt=0.1):
    """Two agents: one turning at ``omega`` from heading ``theta0`` (its headings wrapped to
    (−π, π]), one observed only at the last step."""
    t = np.arange(steps) * dt
    xy = arc(0.0, 0.0, 10.0, theta0, omega, t)
    heading = (theta0 + omega * t + math.pi) % (2 * math.pi) - math.pi
    states = np.zeros((2, steps, 4))
    states[0] = np.column_stack((xy, np.full(steps, 10.0), heading))
    valid = np.ones((2, steps), dtype=bool)
    valid[1, :-1] = False
    return Scene(
        "circle",
        dt,
        t,
        ["turner", "late"],
        ["vehicle", "vehicle"],
        np.full((2, 2), (4.5, 1.8)),
        states,
        np.zeros((2, steps, 2)),
        valid,
    )


@pytest.mark.parametrize("omega,theta0", [(0.65, 0.3), (-0.4, -3.1), (0.7, 3.0)])
def test_yaw_rates_are_read_from_the_headings_across_the_wrap(omega, theta0):
    scene = circling_scene(omega, theta0)
    rates = yaw_rates(scene, 5, ("turner", "late", "absent"))
    assert rates[0] == pytest.approx(omega, abs=1e-9)
    assert rates[1] == 0.0 and rates[2] == 0.0  # not observed 2 steps ago / not in the scene
    assert (yaw_rates(scene, 1, ("turner",)) == 0.0).all()  # no history yet


def test_a_heading_flipped_for_one_step_does_not_read_as_a_turn():
    scene = circling_scene(0.3, 1.0)
    scene.states[0, 4, 3] -= math.pi  # one step of a logged heading turned around
    assert yaw_rates(scene, 5, ("turner",))[0] == pytest.approx(0.3, abs=1e-9)
    # from two headings alone it would read (−π + 0.03)/0.2 s
    two = scene.states[0, 5, 3] - scene.states[0, 4, 3]
    assert abs(((two + math.pi) % (2 * math.pi) - math.pi) / 0.1) > 10
    jitter = circling_scene(0.3, 1.0)
    jitter.states[0, 4, 3] += 0.5  # one noisy heading sample: the median of 3 changes skips it
    assert yaw_rates(jitter, 5, ("turner",))[0] == pytest.approx(0.3, abs=1e-9)


@pytest.mark.parametrize("v,omega", [(17.5, 0.65), (10.0, -0.5), (5.0, 0.6)])
def test_the_chord_flow_stays_within_the_sagitta_of_the_arc(v, omega):
    horizon, theta = 1.0, 0.4
    state = np.array([[3.0, -2.0, v, theta]])
    chords, source = chord_neighbours(state, np.array([omega]), horizon, 0.05)
    assert source.tolist() == [0]
    tau = np.linspace(0.0, horizon, 101)
    path = arc(3.0, -2.0, v, theta, omega, tau)
    th = chords[0, 3]
    chord = state[0, :2] + v * tau[:, None] * np.array((math.cos(th), math.sin(th)))
    tangent = state[0, :2] + v * tau[:, None] * np.array((math.cos(theta), math.sin(theta)))
    sagitta = v / abs(omega) * (1 - math.cos(omega * horizon / 2))
    chord_error = np.linalg.norm(chord - path, axis=1).max()
    tangent_error = np.linalg.norm(tangent - path, axis=1).max()
    # the chord strays by the sagitta plus the little it runs past the arc's end
    assert chord_error <= sagitta + v * horizon * (1 - np.sinc(omega * horizon / 2 / np.pi)) + 1e-9
    assert chord_error < 0.3 * tangent_error
    assert tangent_error == pytest.approx(np.linalg.norm(tangent[-1] - path[-1]))


def test_only_turning_neighbours_get_a_chord():
    states = np.array([[0.0, 0.0, 10.0, 0.0], [5.0, 0.0, 10.0, 1.0], [9.0, 1.0, 3.0, 2.0]])
    chords, source = chord_neighbours(states, np.array([0.01, -0.3, 0.06]), 1.0, 0.05)
    assert source.tolist() == [1, 2]
    np.testing.assert_allclose(chords[:, 3], [1.0 - 0.15, 2.0 + 0.03])
    np.testing.assert_array_equal(chords[:, :3], states[1:, :3])


def test_the_compiled_pass_appends_the_chord_neighbours_and_their_boxes():
    rng = np.random.default_rng(4)
    for count in (0, 1, 3, 12, 40):
        states = rng.normal(size=(count, 4)) * [20.0, 20.0, 8.0, 3.0]
        extents = rng.uniform(1.0, 5.0, (count, 2))
        rates = rng.normal(0.0, 0.2, count)
        rates[rng.random(count) < 0.1] = np.nan  # a NaN yaw rate turns nobody
        chords, source = chord_neighbours(states, rates, 1.0, 0.05)
        got_states, got_extents, got_source = with_chord_neighbours(
            states, extents, rates, 1.0, 0.05
        )
        assert np.array_equal(got_source, source)
        if source.size == 0:
            assert got_states is states and got_extents is extents
            continue
        assert got_states.tobytes() == np.concatenate((states, chords)).tobytes()
        assert got_extents.tobytes() == np.concatenate((extents, extents[source])).tobytes()


def test_the_chord_rows_keep_the_ego_clear_of_a_car_circulating_in_a_roundabout():
    """A simulated roundabout where a car circulating at 17–18 m/s, turning at 0.6–0.7 rad/s,
    ran into the entering ego under the paper's tangent prediction alone."""
    spec = next(s for s in make_scenario_set(120, 0) if s.scenario_id == "sim-roundabout-806201100")
    cfg = EvaluationConfig()
    rc = RolloutConfig(
        neighbour_radius=cfg.neighbour_radius, dt=DT, duration_s=HORIZON_S, stop_on_collision=True
    )
    results = {}
    for chords in (False, True):
        policy = FilteredEgo(replace(cfg.filter, mode="even_split", chord_neighbours=chords))
        results[chords] = rollout(spec, policy, config=rc, nominal=cfg.nominal)
    assert results[False].collision_with is not None
    assert results[True].collision_with is None


def test_yaw_rates_are_numpys_median_for_any_window():
    # many agents with repeated and unchanged headings (exact ties), gaps in the tracks, ids
    # not in the scene, odd and even windows, and a NaN heading (the median is NaN there)
    rng = np.random.default_rng(4)
    agents, steps, dt = 30, 12, 0.1
    for trial in range(40):
        states = rng.normal(size=(agents, steps, 4))
        states[:, :, 3] = rng.choice([0.0, 0.3, -2.9, 3.1, 1.0], (agents, steps))
        states[:, :, 3] += rng.normal(0.0, 0.05, (agents, steps)) * (
            rng.random((agents, steps)) < 0.5
        )
        if trial % 4 == 0:
            states[rng.integers(agents), rng.integers(steps), 3] = np.nan
        valid = rng.random((agents, steps)) < 0.9
        ids = [f"a{k}" for k in range(agents)]
        scene = Scene(
            scene_id="ties",
            dt=dt,
            timestamps=np.arange(steps) * dt,
            agent_ids=ids,
            agent_types=["vehicle"] * agents,
            extents=np.tile([4.5, 1.9], (agents, 1)),
            states=states,
            inputs=np.zeros((agents, steps, 2)),
            valid=valid,
        )
        asked = tuple(rng.choice([*ids, "gone"], 12))
        for window in (1, 2, 3, 4, 5):
            step = int(rng.integers(window, steps))
            want = np.zeros(len(asked))
            for n, agent in enumerate(asked):
                if agent in ids:
                    a = ids.index(agent)
                    if valid[a, step - window : step + 1].all():
                        turns = np.diff(states[a, step - window : step + 1, 3])
                        turns = (turns + 0.5 * math.pi) % math.pi - 0.5 * math.pi
                        want[n] = np.median(turns)
            got = yaw_rates(scene, step, asked, window)
            assert got.tobytes() == (want / dt).tobytes()
