"""Responsibility surfaces (paper Fig. 3, Sec. V-B): γ(ego, x) over the other car's position.

Three static scenes, built synthetically with a map (drivable areas, lanes), right-hand traffic:

- ``two_lane``: the ego drives on a straight two-lane road (both lanes one way); the other car,
  at the same heading and speed, takes every position on the road.
- ``intersection_ahead_behind``: the ego is stopped at the stop line of a four-way
  intersection; the other car, heading the same way, is anywhere in the ego's lane, ahead
  (in or beyond the intersection) or behind.
- ``intersection_crossing``: the ego is stopped at the same place; the other car crosses from
  top to bottom in the southbound lane of the crossing road.

Every panel is one speed: the common speed of both cars in ``two_lane``, the other car's speed
in the two intersection scenes (the ego is stopped there). The grid is scored in one
:class:`Scene` whose step g puts the other car at grid point g, so any γ (a trained
:class:`racbf.learn.annotate.SceneGamma` or a hand-written :data:`racbf.forensics.GammaFn`) scores all of it at
once. Points whose centre is off that road or lane, or where the boxes would overlap, are
masked (NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon
from matplotlib.path import Path as PolygonPath

from racbf.barrier import barrier_terms
from racbf.config import validate_finite
from racbf.constraints import bounded_gamma, even_share
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.forensics.verdict import GammaFn, VerdictConfig
from racbf.geometry import box_corners_np, box_signed_distance
from racbf.viz.drawing import FIGURE_STYLE, draw_map

SURFACE_SCENES = ("two_lane", "intersection_ahead_behind", "intersection_crossing")
TITLES = {
    "two_lane": "Scene 1: two-lane road, both cars at speed v",
    "intersection_ahead_behind": "Scene 2: ego stopped at an intersection, other car ahead/behind",
    "intersection_crossing": "Scene 3: ego stopped at an intersection, other car crossing",
}
MAX_GRID_POINTS = 500_000  # per panel (±25 m at 0.1 m is 501² = 251 001; the default 51²)


@dataclass(frozen=True)
class SurfaceConfig:
    """Grid and scene geometry of the surfaces.

    Attributes:
        speeds: one panel per speed, m/s.
        half_width: the grid spans ±half_width m around the ego in x and y.
        resolution: grid spacing, m; the grid has at most :data:`MAX_GRID_POINTS` points.
        lane_width: m.  car: (length, width) of both cars, m.  dt: the scoring scene's step, s.
    """

    speeds: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0)
    half_width: float = 25.0
    resolution: float = 1.0
    lane_width: float = 3.7
    car: tuple[float, float] = (4.5, 1.9)
    dt: float = 0.1

    def __post_init__(self) -> None:
        validate_finite(self)
        if not self.speeds:
            raise ValueError("speeds: give at least one speed")
        if not (
            self.half_width > 0
            and self.resolution > 0
            and self.lane_width > 0
            and self.dt > 0
            and min(self.car) > 0
        ):
            raise ValueError("half_width, resolution, lane_width, dt and car must be > 0")
        side = (2 * self.half_width + self.resolution / 2) / self.resolution
        side = math.ceil(side) if side < 2**53 else side  # points per axis, as np.arange
        if side * side > MAX_GRID_POINTS:
            raise ValueError(
                f"half_width {self.half_width:g} m at resolution {self.resolution:g} m makes "
                f"{side:g} × {side:g} grid points, over {MAX_GRID_POINTS}: raise "
                "--resolution or lower --half-width"
            )


@dataclass(frozen=True)
class Surface:
    """γ(ego) on a grid for one scene and speed.

    Attributes:
        name: one of :data:`SURFACE_SCENES`.  speed: m/s.
        xs: ``[X]``, ys: ``[Y]`` grid of the other car's centre, world frame (ego frame: the
            ego sits at ``ego_state`` heading +x).
        gamma: ``[Y, X]`` γ(ego, x), NaN where masked.
        ego_state: ``[4]``; car: (length, width); scene_map: the map drawn under the panel.
    """

    name: str
    speed: float
    xs: np.ndarray
    ys: np.ndarray
    gamma: np.ndarray
    ego_state: np.ndarray
    car: tuple[float, float]
    scene_map: SceneMap | None


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _lane(p0, p1, half: float, lane_id: str) -> Lane:
    """A straight lane from ``p0`` to ``p1`` with boundaries ``half`` m to either side."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    left = np.array([-d[1], d[0]]) * half
    return Lane(
        centerline=np.stack([p0, p1]),
        left_boundary=np.stack([p0 + left, p1 + left]),
        right_boundary=np.stack([p0 - left, p1 - left]),
        lane_id=lane_id,
    )


def two_lane_map(length: float, lane_width: float) -> SceneMap:
    """Road along x ∈ [−length, length]: two lanes heading +x, y ∈ [−w, w]."""
    w = lane_width
    return SceneMap(
        drivable_areas=[_rect(-length, length, -w, w)],
        lanes=[
            _lane((-length, -w / 2), (length, -w / 2), w / 2, "right"),
            _lane((-length, w / 2), (length, w / 2), w / 2, "left"),
        ],
    )


def intersection_map(length: float, lane_width: float) -> SceneMap:
    """A four-way intersection at the origin: two two-way roads (one lane each way) crossing."""
    w = lane_width
    lanes = [
        _lane((-length, -w / 2), (length, -w / 2), w / 2, "east"),
        _lane((length, w / 2), (-length, w / 2), w / 2, "west"),
        _lane((w / 2, -length), (w / 2, length), w / 2, "north"),
        _lane((-w / 2, length), (-w / 2, -length), w / 2, "south"),
    ]
    return SceneMap(
        drivable_areas=[_rect(-length, length, -w, w), _rect(-w, w, -length, length)], lanes=lanes
    )


def surface_setup(
    name: str, config: SurfaceConfig
) -> tuple[np.ndarray, float, SceneMap, np.ndarray]:
    """(ego state at speed 0 ``[4]``, the other car's heading, map, and the polygon ``[P, 2]``
    the other car's centre is restricted to: the road in ``two_lane``, the ego's lane when
    ahead/behind, the southbound lane when crossing)."""
    w, span = config.lane_width, config.half_width + 20.0
    if name == "two_lane":
        road = two_lane_map(span, w)
        return np.array([0.0, -w / 2, 0.0, 0.0]), 0.0, road, road.drivable_areas[0]
    if name not in SURFACE_SCENES:
        raise ValueError(f"unknown surface scene {name!r}; known: {', '.join(SURFACE_SCENES)}")
    road = intersection_map(span, w)
    # ego heading east in the east lane, its front 0.5 m before the crossing road's edge
    ego = np.array([-w - 0.5 - config.car[0] / 2, -w / 2, 0.0, 0.0])
    if name == "intersection_ahead_behind":  # in the ego's (eastbound) lane
        return ego, 0.0, road, _rect(-span, span, -w, 0.0)
    return ego, -np.pi / 2, road, _rect(-w, 0.0, -span, span)  # the southbound lane


def surface_scene(
    name: str, speed: float, config: SurfaceConfig = SurfaceConfig()
) -> tuple[Scene, np.ndarray, np.ndarray]:
    """The scoring scene of one panel: agents ("ego", "other"), step g = grid point g.

    Returns:
        (scene, xs ``[X]``, ys ``[Y]``); the scene has ``X·Y`` steps in row-major (y, x) order
        and ``valid`` False for the other car at masked points.
    """
    ego, heading, road, allowed = surface_setup(name, config)
    ego = ego + np.array([0.0, 0.0, speed if name == "two_lane" else 0.0, 0.0])
    r = config.resolution
    xs = ego[0] + np.arange(-config.half_width, config.half_width + r / 2, r)
    ys = ego[1] + np.arange(-config.half_width, config.half_width + r / 2, r)
    gx, gy = np.meshgrid(xs, ys)
    points = np.stack([gx.ravel(), gy.ravel()], -1)
    n = len(points)
    states = np.zeros((2, n, 4))
    states[0] = ego
    states[1, :, :2], states[1, :, 2], states[1, :, 3] = points, speed, heading
    extents = np.tile(np.asarray(config.car, float), (2, 1))
    valid = np.ones((2, n), dtype=bool)
    valid[1] = _on_road(states[1], allowed) & ~_overlaps_ego(states, extents)
    scene = Scene(
        scene_id=f"surface_{name}_v{speed:g}",
        dt=config.dt,
        timestamps=np.arange(n) * config.dt,
        agent_ids=["ego", "other"],
        agent_types=["vehicle", "vehicle"],
        extents=extents,
        states=states,
        inputs=np.zeros((2, n, 2)),
        valid=valid,
        map=road,
    )
    return scene, xs, ys


def _on_road(states: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Box centres of states ``[N, 4]`` inside ``polygon`` -> ``[N]``."""
    return PolygonPath(polygon).contains_points(states[:, :2], radius=1e-9)


def _overlaps_ego(states: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Other car's box overlapping the ego's at each step -> ``[N]`` (exact box distance)."""
    x = torch.as_tensor(states, dtype=torch.float64)
    e = torch.as_tensor(extents, dtype=torch.float64)
    n = x.shape[1]
    sd = box_signed_distance(
        x[0, :, :2], x[0, :, 3], e[0].expand(n, 2), x[1, :, :2], x[1, :, 3], e[1].expand(n, 2)
    )
    return (sd <= 0).numpy()


def responsibility_surface(
    name: str,
    speed: float,
    gamma_fn: GammaFn,
    config: SurfaceConfig = SurfaceConfig(),
    verdict: VerdictConfig | None = None,
) -> Surface:
    """γ(ego, x) of ``gamma_fn`` over the grid of one panel; with ``verdict`` (the model's α,
    barrier and γ bound, :func:`racbf.pipelines.forensics.load_gamma`) the γ in force, bounded
    by the even share where the model says so."""
    scene, xs, ys = surface_scene(name, speed, config)
    steps = np.flatnonzero(scene.valid[1])
    gamma = np.full(scene.num_steps, np.nan)
    if len(steps):
        zeros = np.zeros(len(steps), dtype=np.int64)
        gamma_ego, _ = gamma_fn(scene, steps, zeros, zeros + 1)
        gamma_ego = np.asarray(gamma_ego, dtype=float)
        if verdict is not None and verdict.gamma_bound == "even_share":
            x = torch.as_tensor(scene.states[:, steps], dtype=torch.float64)
            e = torch.as_tensor(scene.extents, dtype=torch.float64)
            n = len(steps)
            terms = barrier_terms(x[0], x[1], e[0].expand(n, 2), e[1].expand(n, 2), verdict.barrier)
            gamma_ego = bounded_gamma(gamma_ego, even_share(terms, verdict.alpha).numpy())
        gamma[steps] = gamma_ego
    return Surface(
        name=name,
        speed=float(speed),
        xs=xs,
        ys=ys,
        gamma=gamma.reshape(len(ys), len(xs)),
        ego_state=scene.states[0, 0],
        car=config.car,
        scene_map=scene.map,
    )


def surface_figure(surfaces: list[Surface]) -> Figure:
    """Heatmap panels of one scene, one per speed, with a shared colour scale."""
    n = len(surfaces)
    (x0, x1), (y0, y1) = _view(surfaces[0])
    aspect = (y1 - y0) / (x1 - x0)
    stacked = aspect < 0.6  # wide road strips read better one above the other
    if stacked:
        size = (9.0, 9.0 * aspect * n + 1.2)
    else:
        height = min(4.2 * aspect, 6.0)
        size = (height / aspect * n + 1.6, height + 1.0)
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    grid = (n, 1) if stacked else (1, n)
    axes = np.atleast_1d(fig.subplots(*grid)).ravel()
    values = np.concatenate([s.gamma[np.isfinite(s.gamma)] for s in surfaces] or [np.zeros(1)])
    lo, hi = (float(values.min()), float(values.max())) if values.size else (0.0, 1.0)
    mesh = None
    for ax, surface in zip(axes, surfaces, strict=True):
        draw_map(ax, surface.scene_map, FIGURE_STYLE)
        mesh = ax.pcolormesh(
            surface.xs,
            surface.ys,
            np.ma.masked_invalid(surface.gamma),
            shading="nearest",
            cmap="viridis",
            vmin=lo,
            vmax=hi,
        )
        ax.add_patch(
            Polygon(
                box_corners_np(surface.ego_state, np.asarray(surface.car)),
                facecolor="gold",
                edgecolor="k",
                lw=1.0,
            )
        )
        (x0, x1), (y0, y1) = _view(surface)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_title(f"v = {surface.speed:g} m/s", fontsize=10)
        ax.set_ylabel("y [m]")
        ax.set_xlabel("x [m]")
    if mesh is not None:
        fig.colorbar(mesh, ax=list(axes), label="γ(ego, x)", shrink=0.9)
    fig.suptitle(TITLES[surfaces[0].name], fontsize=11)
    return fig


def _view(surface: Surface, margin: float = 4.0) -> tuple[tuple[float, float], tuple[float, float]]:
    """Axis limits around the scored cells and the ego."""
    rows, cols = np.nonzero(np.isfinite(surface.gamma))
    xs = np.append(surface.xs[cols], surface.ego_state[0])
    ys = np.append(surface.ys[rows], surface.ego_state[1])
    return (
        (float(xs.min()) - margin, float(xs.max()) + margin),
        (float(ys.min()) - margin, float(ys.max()) + margin),
    )
