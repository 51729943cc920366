"""Crash logs with a known culprit, built by integrating the unicycle (eq. 10) exactly.

Each agent's inputs are given per step; states follow from :func:`racbf.dynamics.step`, so the
scene's states and inputs are consistent, as the fitted ones of a real log would be.
"""

from __future__ import annotations

import numpy as np
import torch

from racbf.data.scene import Lane, Scene, SceneMap
from racbf.dynamics import step

DT = 0.1
CAR = (4.5, 1.9)


def integrate(x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """States ``[A, T, 4]`` from initial states ``[A, 4]`` and inputs ``[A, T, 2]`` (ZOH)."""
    states = [torch.as_tensor(x0, dtype=torch.float64)]
    u = torch.as_tensor(inputs, dtype=torch.float64)
    for t in range(inputs.shape[1] - 1):
        states.append(step(states[-1], u[:, t], DT))
    return torch.stack(states, 1).numpy()


def make_scene(scene_id: str, ids: list[str], x0, inputs, scene_map: SceneMap | None = None):
    inputs = np.asarray(inputs, dtype=float)
    a, t = inputs.shape[:2]
    return Scene(
        scene_id=scene_id,
        dt=DT,
        timestamps=np.arange(t) * DT,
        agent_ids=ids,
        agent_types=["vehicle"] * a,
        extents=np.tile(CAR, (a, 1)),
        states=integrate(np.asarray(x0, dtype=float), inputs),
        inputs=inputs,
        valid=np.ones((a, t), dtype=bool),
        map=scene_map,
    )


def straight_map(length: float = 120.0, lanes: int = 1, width: float = 3.7) -> SceneMap:
    """A straight road along +x from x = −20, ``lanes`` lanes of ``width`` above y = −width/2."""
    y0 = -width / 2
    area = np.array(
        [[-20, y0], [length, y0], [length, y0 + lanes * width], [-20, y0 + lanes * width]]
    )
    lane_list = []
    for k in range(lanes):
        lo, hi = y0 + k * width, y0 + (k + 1) * width
        xs = np.array([-20.0, length])
        lane_list.append(
            Lane(
                centerline=np.stack([xs, np.full(2, (lo + hi) / 2)], 1),
                left_boundary=np.stack([xs, np.full(2, hi)], 1),
                right_boundary=np.stack([xs, np.full(2, lo)], 1),
                lane_id=str(k),
            )
        )
    return SceneMap(drivable_areas=[area], lanes=lane_list)


def rear_end(
    steps: int = 50, follower_accel: float = 2.0, gap: float = 22.0, leader_speed: float = 8.0
) -> Scene:
    """Leader at 8 m/s, constant speed; the follower (10 m/s, 22 m behind) accelerates into it."""
    u = np.zeros((2, steps, 2))
    u[1, :, 0] = follower_accel
    x0 = [[gap, 0.0, leader_speed, 0.0], [0.0, 0.0, 10.0, 0.0]]
    return make_scene("rear_end", ["leader", "follower"], x0, u, straight_map())


def pull_out(steps: int = 60, go_step: int = 15, accel: float = 3.0) -> Scene:
    """The crossing car drives east at 10 m/s with priority; the other waits at a stop 4.8 m
    before its lane, facing north, and pulls out (``accel`` m/s²) at ``go_step``."""
    u = np.zeros((2, steps, 2))
    u[1, go_step:, 0] = accel
    x0 = [[-34.0, 0.0, 10.0, 0.0], [0.0, -8.0, 0.0, np.pi / 2]]
    road = straight_map(length=60.0)
    cross = np.array([[-1.85, -30.0], [1.85, -30.0], [1.85, 30.0], [-1.85, 30.0]])
    return make_scene(
        "pull_out",
        ["crossing", "puller"],
        x0,
        u,
        SceneMap(drivable_areas=[*road.drivable_areas, cross], lanes=road.lanes),
    )


def no_crash(steps: int = 50) -> Scene:
    """A follower that brakes in time behind a slower leader: close, but no contact."""
    u = np.zeros((2, steps, 2))
    u[1, :, 0] = -1.0
    x0 = [[22.0, 0.0, 8.0, 0.0], [0.0, 0.0, 10.0, 0.0]]
    return make_scene("no_crash", ["leader", "follower"], x0, u, straight_map())


def ahead_gamma(scene: Scene, t_idx, i_idx, j_idx, cone_deg: float = 30.0, value: float = 1.0):
    """The intuitive allocation of car following: the car that has the other within ±cone_deg
    ahead of it takes +value, the other −value (even split when neither or both)."""

    def sees(k, m):
        xk, xm = scene.states[k, t_idx], scene.states[m, t_idx]
        d = xm[:, :2] - xk[:, :2]
        bearing = np.arctan2(d[:, 1], d[:, 0]) - xk[:, 3]
        return np.abs(np.angle(np.exp(1j * bearing))) <= np.deg2rad(cone_deg)

    i_idx, j_idx = np.asarray(i_idx), np.asarray(j_idx)
    g = value * (sees(i_idx, j_idx).astype(float) - sees(j_idx, i_idx).astype(float))
    return g, -g


def role_gamma(roles: dict[str, float]):
    """γ by agent id (e.g. the car that must yield +1, the one with right of way −1)."""

    def gamma(scene: Scene, t_idx, i_idx, j_idx):
        ids = np.asarray(scene.agent_ids)
        return (
            np.array([roles[a] for a in ids[np.asarray(i_idx)]], dtype=float),
            np.array([roles[a] for a in ids[np.asarray(j_idx)]], dtype=float),
        )

    return gamma


def write_interaction_csv(scene: Scene, path) -> None:
    """The scene as an INTERACTION track file (the ``csv`` source's format)."""
    import csv

    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "track_id",
                "frame_id",
                "timestamp_ms",
                "agent_type",
                "x",
                "y",
                "vx",
                "vy",
                "psi_rad",
                "length",
                "width",
            ]
        )
        for k in range(scene.num_agents):
            for t in range(scene.num_steps):
                x, y, v, th = scene.states[k, t]
                writer.writerow(
                    [
                        k + 1,
                        t + 1,
                        round(1000 * float(scene.timestamps[t])),
                        "car",
                        x,
                        y,
                        v * np.cos(th),
                        v * np.sin(th),
                        th,
                        *scene.extents[k],
                    ]
                )


def head_on(steps: int = 50, brake: float = -3.5) -> Scene:
    """The oncoming car drifts over the centre line into the other's lane; the car in its own
    lane brakes (``brake``) from 2 s on."""
    u = np.zeros((2, steps, 2))
    u[1, 5:15, 1], u[1, 15:25, 1] = 0.25, -0.25
    u[0, 20:, 0] = brake
    x0 = [[0.0, -1.85, 8.0, 0.0], [70.0, 1.85, 10.0, np.pi]]
    road = straight_map(lanes=2)
    shifted = [area - [0.0, 1.85] for area in road.drivable_areas]
    return make_scene(
        "head_on", ["own_lane", "drifter"], x0, u, SceneMap(drivable_areas=shifted, lanes=[])
    )
