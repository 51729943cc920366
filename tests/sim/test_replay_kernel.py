"""The log replay's compiled passes against the numpy expressions and the separate kernel
calls they replace, bit for bit: the agents present at an instant (the log interpolated, the
live drivers' states over it) and the drivers' leader, IDM and step in one call."""

from __future__ import annotations

import numpy as np

from racbf.agents import route_kernel
from racbf.agents.nominal import NominalConfig, idm_accelerations, idm_parameters
from racbf.data.scene import Scene
from racbf.sim import replay_kernel
from racbf.sim.log_traffic import interpolate_states, sample_interval


def random_log(rng: np.random.Generator, agents: int, steps: int) -> Scene:
    """A scene of ``agents`` tracks over ``steps`` jittered samples, headings across ±π."""
    stamps = np.cumsum(rng.uniform(0.08, 0.12, steps)) - 0.1
    states = rng.normal(size=(agents, steps, 4)) * [30.0, 30.0, 8.0, 3.0]
    states[:, :, 3] = rng.uniform(-np.pi, np.pi, (agents, steps))
    return Scene(
        scene_id="log",
        dt=0.1,
        timestamps=stamps,
        agent_ids=[f"a{k}" for k in range(agents)],
        agent_types=["vehicle"] * agents,
        extents=np.ones((agents, 2)),
        states=states,
        inputs=np.zeros((agents, steps, 2)),
        valid=rng.random((agents, steps)) < 0.8,
    )


def test_log_agents_are_the_interpolated_log_with_the_drivers_over_it():
    rng = np.random.default_rng(0)
    checked = 0
    for trial in range(200):
        agents, steps = int(rng.integers(1, 12)), int(rng.integers(1, 6))
        scene = random_log(rng, agents, steps)
        drivers = rng.permutation(agents)[: rng.integers(0, agents + 1)]
        active, done = rng.random(len(drivers)) < 0.7, rng.random(len(drivers)) < 0.3
        driver_states = rng.normal(size=(len(drivers), 4))
        ego = int(rng.integers(0, agents))
        # at a sample, between two, before the first and past the last
        t = [scene.timestamps[0] - 1.0, scene.timestamps[-1] + 1.0]
        t += [rng.uniform(scene.timestamps[0], scene.timestamps[-1]) for _ in range(3)]
        t += list(scene.timestamps[rng.integers(0, steps, 2)])
        for time in t:
            states, valid = interpolate_states(scene, float(time))
            want = replay_kernel.present_agents(
                states, valid, drivers, active, done, driver_states, ego
            )
            i, w, exact = sample_interval(scene.timestamps, float(time))
            got = replay_kernel.log_agents(
                scene.states, scene.valid, i, w, exact, drivers, active, done, driver_states, ego
            )
            assert np.array_equal(got[0], want[0])
            assert got[1].tobytes() == want[1].tobytes(), (trial, time)
            checked += len(want[0])
    assert checked > 1000


def test_drive_is_the_leaders_the_idm_and_the_step_one_after_the_other():
    rng = np.random.default_rng(1)
    cfg = NominalConfig(extra_accel=0.0)
    for _ in range(100):
        count, others, pairs = int(rng.integers(1, 10)), int(rng.integers(1, 12)), 0
        pairs = int(rng.integers(0, 30))
        row, agent = rng.integers(0, count, pairs), rng.integers(0, others, pairs)
        s, lateral = rng.uniform(0, 100, pairs), rng.normal(0, 2, pairs)
        rel = rng.uniform(-np.pi, np.pi, pairs)
        me_s, me_extents = rng.uniform(0, 100, count), rng.uniform(1, 5, (count, 2))
        everyone, sizes = rng.normal(size=(others, 4)) * 10, rng.uniform(1, 5, (others, 2))
        moving = np.sort(rng.permutation(count + 3)[:count])
        v_m, limit = rng.uniform(-1, 30, count), rng.uniform(0, 30, count)
        state = (rng.uniform(0, 50, count + 3), rng.uniform(0, 30, count + 3))
        length = rng.uniform(20, 120, count + 3)
        leaders = (me_s, me_extents, everyone, sizes, 80.0, 0.3)
        pair_args = (row, agent, s, lateral, np.sin(rel), np.cos(rel))
        want_s, want_v, want_done = state[0].copy(), state[1].copy(), np.zeros(count + 3, bool)
        has, gap, speed = route_kernel.nearest_leaders(count, *pair_args, *leaders)
        acc = idm_accelerations(v_m, limit, has, gap, speed, cfg)
        replay_kernel.advance(
            moving, acc, v_m, want_s, want_v, want_done, length, 0.1, 0.1**2, -8.0
        )
        got_s, got_v, got_done = state[0].copy(), state[1].copy(), np.zeros(count + 3, bool)
        replay_kernel.drive(
            pair_args, leaders, idm_parameters(cfg), moving, v_m, limit,
            got_s, got_v, got_done, length, 0.1, 0.1**2, -8.0,
        )  # fmt: skip
        assert got_s.tobytes() == want_s.tobytes() and got_v.tobytes() == want_v.tobytes()
        assert np.array_equal(got_done, want_done)
