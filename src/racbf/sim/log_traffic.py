"""A recorded scene as the traffic around the ego in closed loop (paper Sec. V-C).

:class:`LogTraffic`: the other agents of a :class:`~racbf.data.scene.Scene` either replay the
log (``"replay"``) or drive along their logged paths with IDM speed control (``"idm"``,
reactive: the ego and every other agent can be their leader). Same interface as
:class:`racbf.sim.agents.HighwayTraffic`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racbf.agents.nominal import NominalConfig, idm_acceleration, leader_gap
from racbf.data.recording import AgentStates
from racbf.data.route import Route
from racbf.data.scene import Scene
from racbf.geometry import wrap_angle
from racbf.sim.agents import EGO_ID

OTHERS_MODES = ("replay", "idm")


def resample_path(points: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Polyline ``[K, 2]`` -> points every ``spacing`` m along it (duplicates removed)."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-3])
    points = points[keep]
    if len(points) < 2:
        return points
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    s = np.append(np.arange(0.0, arc[-1], spacing), arc[-1])
    s = s[np.concatenate([[True], np.diff(s) > 1e-3])]
    return np.stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])], -1)


def interpolate_states(scene: Scene, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Scene states at time ``t`` by linear interpolation -> (``[A, 4]``, valid ``[A]``)."""
    stamps = scene.timestamps
    i = int(np.clip(np.searchsorted(stamps, t, side="right") - 1, 0, len(stamps) - 1))
    if i == len(stamps) - 1 or abs(t - stamps[i]) < 1e-9:
        return scene.states[:, i].copy(), scene.valid[:, i].copy()
    w = (t - stamps[i]) / (stamps[i + 1] - stamps[i])
    s0, s1 = scene.states[:, i], scene.states[:, i + 1]
    dtheta = wrap_angle(s1[:, 3] - s0[:, 3])
    out = s0 + w * (s1 - s0)
    out[:, 3] = s0[:, 3] + w * dtheta
    return out, scene.valid[:, i] & scene.valid[:, i + 1]


@dataclass
class _PathDriver:
    """One logged agent driving its logged path with IDM (state: arc length s, speed v)."""

    index: int
    route: Route
    start_time: float
    s: float = 0.0
    v: float = 0.0
    active: bool = False
    done: bool = False

    def state(self) -> np.ndarray:
        p = self.route.point_at(self.s)
        ahead = self.route.point_at(self.s + 0.5) - self.route.point_at(self.s - 0.5)
        return np.array([p[0], p[1], self.v, np.arctan2(ahead[1], ahead[0])])


class LogTraffic:
    """The other agents of a logged scene, replayed or driven along their paths by IDM.

    In ``"idm"`` mode vehicles and cyclists that move in the log (path ≥ 2 m) follow their
    logged path from their first valid time, with IDM (no extra acceleration) toward a desired
    speed equal to their highest logged speed; they leave at the end of their path. Parked
    vehicles, pedestrians and other agents replay the log in both modes.
    """

    def __init__(
        self,
        scene: Scene,
        ego_index: int,
        mode: str,
        dt: float,
        start_time: float,
        config: NominalConfig | None = None,
    ):
        if mode not in OTHERS_MODES:
            raise ValueError(f"others must be one of {OTHERS_MODES}, got {mode!r}")
        self.scene, self.ego_index, self.mode, self.dt = scene, ego_index, mode, dt
        self.time = start_time
        self.config = config or NominalConfig(extra_accel=0.0)
        self.ego_state: np.ndarray | None = None
        self.drivers = self._make_drivers() if mode == "idm" else {}
        # a logged agent called "ego" that is not the rollout's ego keeps its track as "log-ego"
        self.names = [
            f"log-{a}" if a == EGO_ID and i != ego_index else a
            for i, a in enumerate(scene.agent_ids)
        ]

    def _make_drivers(self) -> dict[int, _PathDriver]:
        drivers = {}
        sc = self.scene
        for a in range(sc.num_agents):
            if a == self.ego_index or sc.agent_types[a] not in ("vehicle", "cyclist"):
                continue
            valid = sc.valid[a] & (sc.timestamps >= self.time - 1e-9)
            if valid.sum() < 2:
                continue
            path = resample_path(sc.states[a, valid, :2])
            if len(path) < 3:
                continue
            limit = max(float(np.abs(sc.states[a, valid, 2]).max()), 0.5)
            route = Route(path, np.full(len(path), limit))
            first = int(np.flatnonzero(valid)[0])
            start = float(sc.timestamps[first])
            drivers[a] = _PathDriver(
                a,
                route,
                start,
                v=max(float(sc.states[a, first, 2]), 0.0),
                active=start <= self.time + 1e-9,  # observed at the start: there from step 0
            )
        return drivers

    def agents(self) -> AgentStates:
        states, valid = interpolate_states(self.scene, self.time)
        for a, d in self.drivers.items():
            valid[a] = d.active and not d.done
            if valid[a]:
                states[a] = d.state()
        valid[self.ego_index] = False
        idx = np.flatnonzero(valid)
        sc = self.scene
        return AgentStates(
            tuple(self.names[i] for i in idx),
            tuple(sc.agent_types[i] for i in idx),
            sc.extents[idx].astype(float),
            states[idx].astype(float),
        )

    def step(self, ego_next: np.ndarray | None = None) -> None:
        """Drivers decide on the current state (ego included), then everyone moves by dt."""
        if self.drivers:
            now = self.agents()
            ego = self.ego_state
            if ego is not None:
                others = np.vstack([now.states, ego[None]])
                ext = np.vstack([now.extents, self.scene.extents[self.ego_index][None]])
            else:
                others, ext = now.states, now.extents
            for d in self.drivers.values():
                self._advance(d, others, ext)
        self.time += self.dt
        self.ego_state = None if ego_next is None else np.asarray(ego_next, dtype=float)

    def _advance(self, d: _PathDriver, others: np.ndarray, extents: np.ndarray) -> None:
        if d.done:
            return
        if not d.active:
            if self.time + self.dt >= d.start_time - 1e-9:
                d.active = True
            return
        me = d.state()
        near = np.linalg.norm(others[:, :2] - me[:2], axis=1)
        keep = (near > 1e-6) & (near < self.config.leader_range + 10.0)
        extent = self.scene.extents[d.index]
        leader = leader_gap(me, extent, d.s, others[keep], extents[keep], d.route, self.config)
        acc = idm_acceleration(d.v, float(d.route.speed_limits[0]), leader, self.config)
        acc = max(acc, -d.v / self.dt, self.config.bounds.accel[0])
        d.s += d.v * self.dt + 0.5 * acc * self.dt**2
        d.v = max(d.v + acc * self.dt, 0.0)
        d.done = d.s >= d.route.length
