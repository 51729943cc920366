"""Interaction pairs against a brute-force loop (racbf.data.pairs)."""

from __future__ import annotations

import math

import numpy as np

from racbf.data import pairs
from racbf.data.scene import Scene


def random_scene(seed: int, agents: int = 12, steps: int = 9) -> Scene:
    rng = np.random.default_rng(seed)
    states = np.zeros((agents, steps, 4))
    states[..., :2] = rng.uniform(-40, 40, (agents, steps, 2))
    states[..., 3] = rng.uniform(-np.pi, np.pi, (agents, steps))
    types = list(rng.choice(["vehicle", "vehicle", "pedestrian", "cyclist"], agents))
    return Scene(
        scene_id=f"random{seed}",
        dt=0.1,
        timestamps=np.arange(steps) * 0.1,
        agent_ids=[str(k) for k in range(agents)],
        agent_types=types,
        extents=np.full((agents, 2), [4.0, 2.0]),
        states=states,
        inputs=np.zeros((agents, steps, 2)),
        valid=rng.random((agents, steps)) < 0.8,
    )


def brute_force(scene: Scene, theta_max_deg: float, radius: float, vehicles_only: bool):
    rows = []
    for t in range(scene.num_steps):
        for i in range(scene.num_agents):
            for j in range(i + 1, scene.num_agents):
                if not (scene.valid[i, t] and scene.valid[j, t]):
                    continue
                if vehicles_only and "pedestrian" in (scene.agent_types[i], scene.agent_types[j]):
                    continue
                if vehicles_only and "cyclist" in (scene.agent_types[i], scene.agent_types[j]):
                    continue
                d = scene.states[i, t, 3] - scene.states[j, t, 3]
                dtheta = abs(math.degrees(math.atan2(math.sin(d), math.cos(d))))
                dist = math.dist(scene.states[i, t, :2], scene.states[j, t, :2])
                if dtheta <= theta_max_deg and dist <= radius:
                    rows.append((i, j, t))
    return sorted(rows, key=lambda r: (r[2], r[0], r[1]))


def test_pairs_match_brute_force():
    for seed in range(4):
        scene = random_scene(seed)
        for theta, radius, only in [(100.0, 30.0, True), (45.0, 60.0, False), (180.0, 1e3, True)]:
            got = pairs(scene, theta_max_deg=theta, radius=radius, vehicles_only=only)
            assert got.dtype == np.int64 and got.shape[1] == 3
            assert [tuple(r) for r in got.tolist()] == brute_force(scene, theta, radius, only)


def test_heading_threshold_wraps_around_pi():
    scene = random_scene(0, agents=2, steps=1)
    states = scene.states.copy()
    states[:, 0, :2] = [[0, 0], [5, 0]]
    states[:, 0, 3] = [np.deg2rad(170.0), np.deg2rad(-170.0)]  # 20° apart across ±π
    valid = np.ones((2, 1), bool)
    scene = Scene(
        scene.scene_id,
        0.1,
        scene.timestamps,
        ["a", "b"],
        ["vehicle"] * 2,
        scene.extents,
        states,
        scene.inputs,
        valid,
    )
    assert pairs(scene, theta_max_deg=25.0).tolist() == [[0, 1, 0]]
    assert pairs(scene, theta_max_deg=15.0).shape == (0, 3)
    assert pairs(scene, radius=4.9).shape == (0, 3)


def test_no_vehicles_gives_empty_array():
    scene = random_scene(1, agents=1, steps=3)
    assert pairs(scene).shape == (0, 3)
