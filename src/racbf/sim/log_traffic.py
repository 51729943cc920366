"""A recorded scene as the traffic around the ego in closed loop (paper Sec. V-C).

:class:`LogTraffic`: the other agents of a :class:`~racbf.data.scene.Scene` either replay the
log (``"replay"``) or drive along their logged paths with IDM speed control (``"idm"``,
reactive: the ego and every other agent can be their leader). Same interface as
:class:`racbf.sim.agents.HighwayTraffic`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racbf.agents import route_kernel
from racbf.agents.nominal import NominalConfig, idm_parameters
from racbf.barrier_kernel import kernel_array
from racbf.data.recording import AgentStates
from racbf.data.route import Route
from racbf.data.scene import Scene
from racbf.geometry import arctan2, wrap_angle
from racbf.sim import path_kernel, replay_kernel
from racbf.sim.agents import EGO_ID

OTHERS_MODES = ("replay", "idm")
_NO_STATES = np.zeros((0, 4))  # the driver states of a replay without drivers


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


def sample_interval(stamps: np.ndarray, t: float) -> tuple[int, float, bool]:
    """Where time ``t`` (s) falls among the samples ``stamps [T]``: (i, w, exact), sample i
    alone when ``exact`` (at it within 1e-9 s, or at or past the last), else between samples
    i and i + 1 at weight w."""
    i = min(max(int(np.searchsorted(stamps, t, side="right")) - 1, 0), len(stamps) - 1)
    if i == len(stamps) - 1 or abs(t - stamps[i]) < 1e-9:
        return i, 0.0, True
    return i, (t - stamps[i]) / (stamps[i + 1] - stamps[i]), False


def interpolate_states(scene: Scene, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Scene states at time ``t`` by linear interpolation -> (``[A, 4]``, valid ``[A]``)."""
    i, w, exact = sample_interval(scene.timestamps, t)
    if exact:
        return scene.states[:, i].copy(), scene.valid[:, i].copy()
    s0, s1 = scene.states[:, i], scene.states[:, i + 1]
    dtheta = wrap_angle(s1[:, 3] - s0[:, 3])
    out = s0 + w * (s1 - s0)
    out[:, 3] = s0[:, 3] + w * dtheta
    return out, scene.valid[:, i] & scene.valid[:, i + 1]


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
        self.drivers = (
            self._make_drivers()
            if mode == "idm"
            else _Drivers.pack([], [], [], [], scene.extents, 0.0)
        )
        self._now: AgentStates | None = None  # the agents at ``time`` (computed once)
        # the rows, ids, types and extents of the agents present, while the same agents are
        self._present: tuple[np.ndarray, tuple[str, ...], tuple[str, ...], np.ndarray] | None = None
        # a logged agent called "ego" that is not the rollout's ego keeps its track as "log-ego"
        self.names = [
            f"log-{a}" if a == EGO_ID and i != ego_index else a
            for i, a in enumerate(scene.agent_ids)
        ]
        # the log's states and valid flags as the compiled pass takes them (writeable,
        # C-contiguous: copied once where a loaded scene's are not); None for another dtype
        self._log = None
        if scene.states.dtype == np.float64 and scene.valid.dtype == np.bool_:
            self._log = (
                kernel_array(scene.states, np.float64),
                kernel_array(scene.valid, np.bool_),
            )

    def _make_drivers(self) -> _Drivers:
        rows, routes, starts, speeds = [], [], [], []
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
            first = int(np.flatnonzero(valid)[0])
            rows.append(a)
            routes.append(Route(path, np.full(len(path), limit)))
            starts.append(float(sc.timestamps[first]))
            speeds.append(max(float(sc.states[a, first, 2]), 0.0))
        return _Drivers.pack(rows, routes, starts, speeds, sc.extents, self.time)

    def agents(self) -> AgentStates:
        if self._now is None:
            self._now = self._agents()
        return self._now

    def _agents(self) -> AgentStates:
        d = self.drivers
        driver_states = d.states() if d.count else _NO_STATES
        if self._log is not None:  # float64 log: interpolated in the compiled pass
            i, w, exact = sample_interval(self.scene.timestamps, self.time)
            idx, present = replay_kernel.log_agents(
                *self._log, i, w, exact, d.rows, d.active, d.done, driver_states, self.ego_index
            )
        else:
            states, valid = interpolate_states(self.scene, self.time)
            idx, present = replay_kernel.present_agents(
                states, valid, d.rows, d.active, d.done, driver_states, self.ego_index
            )
        if self._present is None or not np.array_equal(self._present[0], idx):
            sc = self.scene
            extents = sc.extents[idx].astype(float)
            extents.flags.writeable = False  # shared by the steps with the same agents
            self._present = (
                idx,
                tuple(self.names[i] for i in idx),
                tuple(sc.agent_types[i] for i in idx),
                extents,
            )
        _, ids, types, extents = self._present
        return AgentStates(ids, types, extents, present)

    def step(self, ego_next: np.ndarray | None = None) -> None:
        """Drivers decide on the current state (ego included), then everyone moves by dt."""
        if self.drivers.count:
            now = self.agents()
            ego = self.ego_state
            if ego is not None:
                others = np.vstack([now.states, ego[None]])
                ext = np.vstack([now.extents, self.scene.extents[self.ego_index][None]])
            else:
                others, ext = now.states, now.extents
            self._advance(others, ext)
        self.time += self.dt
        self._now = None
        self.ego_state = None if ego_next is None else np.asarray(ego_next, dtype=float)

    def _advance(self, others: np.ndarray, extents: np.ndarray) -> None:
        """Every driver's IDM step at once on the same snapshot ``others [M, 4]``: a driver not
        yet active becomes active (and moves from the next step on)."""
        d, cfg, dt = self.drivers, self.config, self.dt
        moving = replay_kernel.moving_drivers(d.active, d.done, d.start_time, self.time + dt)
        if len(moving) == 0:
            return
        me_xy, me_s, corridor, me_extents, v, limit = replay_kernel.moving_inputs(
            moving, d.states(), d.s, d.extents, d.v, d.limit, float(cfg.corridor_margin)
        )
        # the pairs that can be leaders (the others are never inside the corridor ahead)
        row, agent, s, lateral, seg_x, seg_y = path_kernel.project_leaders(
            d.points,
            d.arc,
            d.offsets,
            d.boxes,
            d.box_offsets,
            moving,
            me_xy,
            others,
            cfg.leader_range + 10.0,
            me_s,
            corridor,
            0.5 * np.hypot(extents[:, 0], extents[:, 1]),
            cfg.leader_range,
        )
        rel = others[agent, 3] - arctan2(seg_y, seg_x)
        replay_kernel.drive(
            (row, agent, s, lateral, np.sin(rel), np.cos(rel)),
            (
                me_s,
                me_extents,
                others,
                extents,
                float(cfg.leader_range),
                float(cfg.corridor_margin),
            ),
            idm_parameters(cfg),
            moving,
            v,
            limit,
            d.s,
            d.v,
            d.done,
            d.length,
            dt,
            dt**2,
            float(cfg.bounds.accel[0]),
        )
        d.invalidate()


@dataclass
class _Drivers:
    """The path drivers of a :class:`LogTraffic`, as arrays over drivers ``[D]``.

    Attributes:
        rows: each driver's agent index in the scene.
        points ``[P, 2]``, arc ``[P]``, offsets ``[D + 1]``: the packed paths
            (:mod:`racbf.agents.route_kernel`); length: each path's length, m.
        boxes ``[Q, 4]``, box_offsets ``[D + 1]``: the paths' bounding boxes
            (:func:`racbf.sim.path_kernel.chunk_boxes`).
        limit: desired speed (the top logged speed), m/s; start_time: first valid time, s.
        extents ``[D, 2]``; s: arc length, m; v: speed, m/s; active, done: flags.
    """

    rows: np.ndarray
    points: np.ndarray
    arc: np.ndarray
    offsets: np.ndarray
    boxes: np.ndarray
    box_offsets: np.ndarray
    length: np.ndarray
    limit: np.ndarray
    start_time: np.ndarray
    extents: np.ndarray
    s: np.ndarray
    v: np.ndarray
    active: np.ndarray
    done: np.ndarray
    _states: np.ndarray | None = None

    @property
    def count(self) -> int:
        return len(self.rows)

    @classmethod
    def pack(
        cls,
        rows: list[int],
        routes: list[Route],
        starts: list[float],
        speeds: list[float],
        extents: np.ndarray,
        time: float,
    ) -> _Drivers:
        sizes = [len(r.points) for r in routes]
        start = np.array(starts, dtype=float)
        points = np.concatenate([r.points for r in routes]) if routes else np.zeros((0, 2))
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        boxes, box_offsets = path_kernel.chunk_boxes(points, offsets)
        return cls(
            rows=np.array(rows, dtype=np.int64),
            points=points,
            arc=np.concatenate([r.arc_length for r in routes]) if routes else np.zeros(0),
            offsets=offsets,
            boxes=boxes,
            box_offsets=box_offsets,
            length=np.array([r.length for r in routes], dtype=float),
            limit=np.array([float(r.speed_limits[0]) for r in routes], dtype=float),
            start_time=start,
            extents=extents[rows].astype(float).reshape(-1, 2),
            s=np.zeros(len(rows)),
            v=np.array(speeds, dtype=float),
            active=start <= time + 1e-9,  # observed at the start: there from step 0
            done=np.zeros(len(rows), dtype=bool),
        )

    def states(self) -> np.ndarray:
        """``[D, 4]`` (x, y, v, θ) of every driver on its path (θ along the path at s)."""
        if self._states is None:
            xy, chord = route_kernel.path_poses(self.points, self.arc, self.offsets, self.s)
            out = np.empty((len(self.s), 4))
            out[:, :2], out[:, 2], out[:, 3] = xy, self.v, arctan2(chord[:, 1], chord[:, 0])
            self._states = out
        return self._states

    def invalidate(self) -> None:
        self._states = None
