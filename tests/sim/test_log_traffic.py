"""The log replay's vectorised path drivers against a per-agent reference IDM step, written
out here with numpy (projection onto each path, nearest leader in its corridor, IDM), and the
compiled route projection and vectorised yaw rates against their per-point definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racbf.agents.nominal import NominalConfig, idm_acceleration, idm_accelerations, project
from racbf.agents.prediction import yaw_rates
from racbf.data.route import Route
from racbf.data.scene import Scene
from racbf.sim.log_traffic import LogTraffic, resample_path

DT = 0.1


def curved_scene(seed: int = 0) -> Scene:
    """Ego and 6 vehicles on two bending lanes (one enters at 1 s, one parked), a pedestrian."""
    rng = np.random.default_rng(seed)
    t = np.arange(61) * DT
    ids, types, states, valid = [], [], [], []
    for k in range(8):
        lane = k % 2
        x0 = 8.0 * k + rng.uniform(0, 2)
        speed = 0.0 if k == 5 else rng.uniform(6, 14)
        x = x0 + speed * t
        y = 3.5 * lane + 4.0 * np.sin(x / 40.0)
        theta = np.arctan2(np.gradient(y), np.gradient(x) + 1e-9)
        states.append(np.column_stack([x, y, np.full_like(t, speed), theta]))
        v = np.ones(len(t), bool)
        if k == 3:
            v[:10] = False  # enters the scene at 1 s
        valid.append(v)
        ids.append("ego" if k == 0 else f"car{k}")
        types.append("pedestrian" if k == 7 else "vehicle")
    return Scene(
        "curves",
        DT,
        t,
        ids,
        types,
        np.tile([4.5, 1.9], (8, 1)),
        np.stack(states),
        np.zeros((8, len(t), 2)),
        np.stack(valid),
    )


class ReferenceDriver:
    """One path driver stepped on its own: the per-agent rule of the log replay."""

    def __init__(self, scene: Scene, a: int, time: float):
        valid = scene.valid[a] & (scene.timestamps >= time - 1e-9)
        path = resample_path(scene.states[a, valid, :2])
        self.route = Route(path, np.zeros(len(path)))
        self.v0 = max(float(np.abs(scene.states[a, valid, 2]).max()), 0.5)
        first = int(np.flatnonzero(valid)[0])
        self.start = float(scene.timestamps[first])
        self.s, self.v = 0.0, max(float(scene.states[a, first, 2]), 0.0)
        self.active, self.done = self.start <= time + 1e-9, False
        self.extent = scene.extents[a]

    def state(self) -> np.ndarray:
        r = self.route
        ahead = r.point_at(self.s + 0.5) - r.point_at(self.s - 0.5)
        return np.array([*r.point_at(self.s), self.v, math.atan2(ahead[1], ahead[0])])

    def leader(self, others: np.ndarray, extents: np.ndarray, cfg: NominalConfig):
        me = self.state()
        best = None
        for x, e in zip(others, extents, strict=True):
            d = math.hypot(x[0] - me[0], x[1] - me[1])
            if not 1e-6 < d < cfg.leader_range + 10.0:
                continue
            s, lat, heading = (q[0] for q in self.route.project(x[None, :2]))
            rel = x[3] - heading
            across = abs(e[0] / 2 * math.sin(rel)) + abs(e[1] / 2 * math.cos(rel))
            along = abs(e[0] / 2 * math.cos(rel)) + abs(e[1] / 2 * math.sin(rel))
            gap = s - self.s
            corridor = abs(lat) < self.extent[1] / 2 + across + cfg.corridor_margin
            if 0 < gap < cfg.leader_range and corridor and (best is None or gap < best[0]):
                best = (gap, gap - self.extent[0] / 2 - along, x[2] * math.cos(rel))
        return None if best is None else best[1:]

    def advance(self, others, extents, time: float, cfg: NominalConfig) -> None:
        if self.done:
            return
        if not self.active:
            self.active = time + DT >= self.start - 1e-9
            return
        leader = self.leader(others, extents, cfg)
        acc = cfg.accel_max * (1 - (self.v / self.v0) ** cfg.delta)
        if leader is not None:
            gap, v_lead = leader
            s_star = cfg.min_gap + max(
                0.0,
                self.v * cfg.time_headway
                + self.v * (self.v - v_lead) / (2 * math.sqrt(cfg.accel_max * cfg.decel_comfort)),
            )
            acc = cfg.bounds.accel[0] if gap <= 0.05 else acc - cfg.accel_max * (s_star / gap) ** 2
        acc = max(acc, -self.v / DT, cfg.bounds.accel[0])
        self.s += self.v * DT + 0.5 * acc * DT**2
        self.v = max(self.v + acc * DT, 0.0)
        self.done = self.s >= self.route.length


def test_vectorised_drivers_follow_the_per_agent_reference():
    scene = curved_scene()
    cfg = NominalConfig(extra_accel=0.0)
    traffic = LogTraffic(scene, 0, "idm", DT, 0.0)
    drivers = {a: ReferenceDriver(scene, a, 0.0) for a in (1, 2, 3, 4, 6)}  # 5 parked, 7 walks
    assert list(traffic.drivers.rows) == list(drivers)
    ego = scene.states[0, 0].copy()
    traffic.ego_state = ego
    time = 0.0
    for k in range(50):
        got = traffic.agents()
        for a, d in drivers.items():
            name = scene.agent_ids[a]
            assert (name in got.ids) == (d.active and not d.done), (k, name)
            if name in got.ids:
                np.testing.assert_allclose(got.states[got.ids.index(name)], d.state(), atol=1e-9)
        for a in (5, 7):  # replayed from the log
            np.testing.assert_allclose(
                got.states[got.ids.index(scene.agent_ids[a])], scene.states[a, k]
            )
        everyone = np.vstack([got.states, ego[None]])
        extents = np.vstack([got.extents, scene.extents[0][None]])
        for d in drivers.values():
            d.advance(everyone, extents, time, cfg)
        ego = ego + np.array([ego[2] * DT * math.cos(ego[3]), ego[2] * DT * math.sin(ego[3]), 0, 0])
        traffic.step(ego)
        time += DT
    assert drivers[3].active  # the late car came in
    assert min(d.v - d.v0 for d in drivers.values()) < -1.0  # someone braked for a leader


def test_compiled_projection_is_the_route_projection():
    rng = np.random.default_rng(3)
    for _ in range(20):
        pts = np.cumsum(rng.normal(size=(rng.integers(2, 40), 2)) + [1.0, 0.0], axis=0)
        route = Route(pts, np.ones(len(pts)))
        xy = rng.uniform(pts.min(0) - 5, pts.max(0) + 5, size=(rng.integers(1, 30), 2))
        for got, want in zip(project(route, xy), route.project(xy), strict=True):
            np.testing.assert_array_equal(got, want)


def test_yaw_rates_are_the_median_turn_of_each_observed_neighbour():
    scene = curved_scene(1)
    scene.valid[4, 18] = False  # not observed at one of the last steps: rate 0
    step, ids = 20, ("car1", "car4", "nobody", "car6", "ego")
    got = yaw_rates(scene, step, ids)
    for n, agent in enumerate(ids):
        if agent not in scene.agent_ids or agent == "car4":
            assert got[n] == 0.0
            continue
        a = scene.agent_ids.index(agent)
        turns = [
            (scene.states[a, t + 1, 3] - scene.states[a, t, 3] + math.pi / 2) % math.pi
            - math.pi / 2
            for t in range(step - 3, step)
        ]
        assert got[n] == pytest.approx(sorted(turns)[1] / DT, abs=1e-12)
    assert np.any(got != 0.0)


def test_idm_of_many_drivers_is_the_scalar_idm_bit_for_bit():
    rng = np.random.default_rng(5)
    cfg = NominalConfig(extra_accel=0.0)
    v, v0 = rng.uniform(-1, 30, 2000), rng.uniform(0, 30, 2000)
    has = rng.random(2000) < 0.7
    gap, v_lead = rng.uniform(-1, 60, 2000), rng.uniform(0, 30, 2000)
    got = idm_accelerations(v, v0, has, gap, v_lead, cfg)
    want = [
        idm_acceleration(float(v[k]), float(v0[k]), (float(gap[k]), float(v_lead[k])), cfg)
        if has[k]
        else idm_acceleration(float(v[k]), float(v0[k]), None, cfg)
        for k in range(2000)
    ]
    np.testing.assert_array_equal(got, want)
