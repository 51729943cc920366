"""Collision finding (racbf.forensics.crashes) against closed forms and shapely polygons."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racbf.data.scene import Scene
from racbf.forensics import find_crashes
from tests.forensics.scenes import CAR, no_crash, pull_out, rear_end


def test_rear_end_first_contact_matches_closed_form():
    # leader x = 22 + 8 t, follower x = 10 t + t² (a = 2): gap 22 − 2t − t² < 4.5 (car length)
    crashes = find_crashes(rear_end())
    assert len(crashes) == 1
    crash = crashes[0]
    t_contact = -1.0 + math.sqrt(1.0 + 17.5)
    step = math.ceil(t_contact / 0.1 - 1e-9)
    assert (crash.agent_a, crash.agent_b) == (0, 1)
    assert crash.step == step
    assert crash.time == pytest.approx(step * 0.1)
    t = step * 0.1
    assert crash.depth == pytest.approx(CAR[0] - (22 - 2 * t - t * t), abs=1e-9)


def test_pull_out_and_no_crash():
    assert len(find_crashes(pull_out())) == 1
    assert find_crashes(no_crash()) == []


def _random_scene(seed: int, agents: int = 9, steps: int = 12) -> Scene:
    rng = np.random.default_rng(seed)
    states = np.zeros((agents, steps, 4))
    states[..., :2] = rng.uniform(-9, 9, (agents, steps, 2))
    states[..., 3] = rng.uniform(-np.pi, np.pi, (agents, steps))
    return Scene(
        scene_id=f"random{seed}",
        dt=0.1,
        timestamps=np.arange(steps) * 0.1,
        agent_ids=[f"a{k}" for k in range(agents)],
        agent_types=list(rng.choice(["vehicle", "vehicle", "pedestrian"], agents)),
        extents=rng.uniform([2.0, 0.8], [5.5, 2.2], (agents, 2)),
        states=states,
        inputs=np.zeros((agents, steps, 2)),
        valid=rng.random((agents, steps)) < 0.85,
    )


def _polygon(state, extent):
    from shapely.geometry import Polygon

    c, s = math.cos(state[3]), math.sin(state[3])
    half = 0.5 * np.asarray(extent)
    corners = [
        state[:2] + np.array([c * dx - s * dy, s * dx + c * dy])
        for dx, dy in (
            (half[0], half[1]),
            (-half[0], half[1]),
            (-half[0], -half[1]),
            (half[0], -half[1]),
        )
    ]
    return Polygon(corners)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("vehicles_only", [True, False])
def test_against_shapely_brute_force(seed, vehicles_only):
    pytest.importorskip("shapely")
    scene = _random_scene(seed)
    expected = {}
    for t in range(scene.num_steps):
        for i in range(scene.num_agents):
            for j in range(i + 1, scene.num_agents):
                if not (scene.valid[i, t] and scene.valid[j, t]):
                    continue
                if vehicles_only and "pedestrian" in (scene.agent_types[i], scene.agent_types[j]):
                    continue
                overlap = (
                    _polygon(scene.states[i, t], scene.extents[i])
                    .intersection(_polygon(scene.states[j, t], scene.extents[j]))
                    .area
                )
                if overlap > 1e-9:
                    expected.setdefault((i, j), []).append(t)
    found = find_crashes(scene, vehicles_only=vehicles_only)
    assert expected, "the random scene should contain overlaps"
    assert {(c.agent_a, c.agent_b): c.step for c in found} == {
        k: min(v) for k, v in expected.items()
    }
    assert all(c.contact_steps == len(expected[(c.agent_a, c.agent_b)]) for c in found)
    assert [c.time for c in found] == sorted(c.time for c in found)


def test_min_depth_and_invalid_steps():
    scene = rear_end()
    crash = find_crashes(scene)[0]
    assert find_crashes(scene, min_depth=crash.max_depth + 1e-6) == []
    deeper = find_crashes(scene, min_depth=crash.depth + 1e-6)[0]
    assert deeper.step > crash.step
    valid = scene.valid.copy()
    valid[1, crash.step] = False  # the follower is not observed at the first contact step
    hidden = Scene(**{**scene.__dict__, "valid": valid})
    assert find_crashes(hidden)[0].step == crash.step + 1
    assert not crash.preexisting


def test_overlap_at_first_joint_observation_is_preexisting():
    scene = rear_end()
    crash = find_crashes(scene)[0]
    valid = scene.valid.copy()
    valid[0, : crash.step + 2] = False  # the leader's track starts inside the follower
    late = find_crashes(Scene(**{**scene.__dict__, "valid": valid}))[0]
    assert late.step == crash.step + 2 and late.preexisting
