"""Road-boundary CBFs: affine rows that keep the ego's box inside the map's drivable area.

The drivable area is the map's drivable region (:mod:`racbf.data.drivable`: the union of its
drivable polygons, cracks between them closed); its boundary is cut into straight
segments, oriented so the road lies to the left (outward normal n on the right). Near the ego each
segment is taken as its half-plane, with the signed room d = −n·(q − a) − d̲ of a point q (a: the
segment's start; d > 0 inside).

The backup flow turns at a constant curvature κ: κ = 0 is the straight flow of the pairwise
barrier; ``follow_route`` adds the arc of the ego's route (its mean curvature over the flow's
length), so a flow along a curved lane stays in the lane. With both, h_road is the larger of the
two backups' (a max of CBFs: the rows are those of the one with more room, which holds ḣ ≥ −αh
for the max), also where neither is ≥ 0, unless the box itself is already over an edge: then
the straight one is used. A logged ego whose route cuts a corner over the curb starts with its
box over the edge, and the route's arc keeps it there (on a Waymo window, the whole rollout)
where the straight one drives ahead onto the road. After σ m along it (σ: the distance travelled) a box
corner c_k is at

    q_k(σ) = p + σ S(κσ/2) e_{θ+κσ/2} + R(θ + κσ) c_k,      S(x) = sin(x)/x,

the chord of the arc plus the turned corner. The least room over the flow is taken at
``samples`` points σ = f σ_e, f evenly in [0, 1] (σ_e: the flow's end), the sampled backup
trajectory of backup-set CBFs. On a straight flow d is affine in σ and monotone, so its ends
alone are exact; on an arc the sampled minimum can exceed the true one by about
κ (Δσ)²/8 (Δσ = σ_e/(samples − 1): 0.08 m at κ = 1/50 m⁻¹, σ_e = 17 m, 4 samples), within d̲.
κ is held fixed over a control step (a parameter of the row, not differentiated), so

    h_road = min over segments s, corners k, samples f of d_s(q_k(f σ_e)).

Two backups (``RoadConfig.brake``):

* idle (``brake`` = 0, the pairwise barrier's, :mod:`racbf.barrier`): v constant for T s,
  σ_e = vT. NOT forward invariant for an edge across the path (a merge lane's end): on such
  an edge at h_road = 0, ḣ ≥ −α h needs a ≤ −v/T, beyond the input box (−9 m/s²) above 9 m/s,
  and h_road ≥ 0 does not mean the car can stop in time (v²/2b > vT above 2bT = 18 m/s).
* braking (``brake`` = b > 0): a = −b until the car stands, then stands; σ_e = v|v|/2b. The
  car at σ_e stays there, so h_road ≥ 0 means this backup keeps the box inside every near
  edge's half-plane for all time, along or across the lane, and applying it (a = −b, ω = κv,
  in the box for b ≤ 9) gives ḣ_road ≥ 0 on every branch: the rows are feasible on their own.

Corners against edges miss one contact: a reflex vertex of the boundary (an island's tip, a
spike of the edge) poking into the box between its corners. Each reflex vertex P near the ego
adds the branch "P's distance to the box along the flow" (:mod:`racbf.control.road_kernel`;
C¹ outside the box, so no switching between faces), taken at ``TIP_SAMPLES`` points and, since
it samples one continuous minimum, imposed at its least sample alone.

h_road is a minimum of smooth branches. Like the heading kink (:mod:`racbf.control.filter`), the
nonsmooth-CBF condition L_g d·u + L_f d + α d ≥ 0 is imposed for every *almost active* branch:
the branches within ``active`` metres of each segment's least one, whose point projects onto
the segment (± ``span`` m beyond an end where the boundary is convex, none where it is reflex,
e.g. an island's tip between two roads; the segment's line beyond its ends is not a road edge;
for a flow that carries the corner across the segment's line between two samples, the point
where it crosses), of segments the box centre is not already beyond (those edges belong to
another road, e.g. the carriageway beside an on-ramp); a point beyond a segment's line counts
for it only if that segment is the nearest to it of those it counts for (inside a thin sliver
of non-road the nearest side is the way out; a far side's half-plane overstates the depth).
The rows belong to the ego alone (a static boundary has no other agent to share with):

    ∂d/∂v = −(∂σ/∂v) n·(e_{θ+κσ} + κ R(θ+κσ) c_k⊥),
    ∂d/∂θ = −n·(σ S(κσ/2) e⊥_{θ+κσ/2} + R(θ+κσ) c_k⊥),      L_f d = −v n·e_θ,

with ∂σ/∂v = f T (idle) or f |v|/b (braking); at κ = 0 these are the straight flow's
−(∂σ/∂v) n·e_θ and −n·(σ e_θ⊥ + R(θ) c_k⊥).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from racbf.config import validate_finite
from racbf.control.road_kernel import arc_rows, near_segments, pick_arcs, route_arcs
from racbf.data.drivable import drivable_region
from racbf.data.route import Route
from racbf.data.scene import SceneMap

SIMPLIFY_M = 0.05  # the boundary is simplified to this tolerance, m
MIN_CURVE_SPAN_M = 2.0  # the route's curvature is averaged over at least this, m
MAX_CURVATURE = 0.25  # |κ| of the backup arc at most this (a 4 m radius), 1/m
TIP_SAMPLES = 16  # points along the flow where a reflex vertex's distance to the box is taken


@dataclass(frozen=True)
class RoadConfig:
    """Road-boundary rows.

    Attributes:
        enabled: add the rows wherever the policy has a map.
        d_min: d̲, room kept between the box and the edge, m.
        radius: segments farther than this (plus σ_e for the braking backup) from the ego's
            centre are ignored, m.
        active: branches within this of a segment's least d get rows (almost active), m.
        span: a branch counts where its point projects onto the segment ± this, m (beyond an
            end where the boundary is convex; at a reflex end, 0).
        priority: the rows enter the QP multiplied by this (same constraint set, ℓ1 slack
            penalty ρ·priority): < 1 makes the filter give up road room before it gives up a
            collision row when both cannot hold. 1 by default: on the 12 simulated scenarios
            0.1 turned 2 highway collisions into 44–77 % of the rollout off road, 0.5 changed
            nothing (``bench/experiments/filter_weights.py``).
        brake: b of the braking backup, m/s² (module docstring); 0 = the idle backup of the
            pairwise barrier (the default). Braking (e.g. 6) is sound for edges across the path
            (only it stops a car at 30 m/s before a road's end, tests/control/test_road.py) and
            on 12 simulated scenarios changed no collision or off-road figure (distance
            −0.2 %), but it ignores steering: a car at 20 m/s, 0.1 rad toward a side edge 1 m
            away starts far outside its safe set, and the infeasible QP then brakes at
            −9 m/s² instead of steering and leaves the road.
        follow_route: besides the straight backup flow, one turning at the route's mean
            curvature over its length, the one with more room used (module docstring; the
            caller that has the route passes :func:`backup_arcs`); False: straight only.
        samples: points along the flow where the corners' room is taken (≥ 2; 2 = its ends,
            exact for a straight flow).
        alpha: α of the rows' class-K function α(d) = α d, 1/s (the pairwise rows keep the
            filter's α). The boundary is a polyline: along a curve the backup arc follows, a
            corner's room to the chords rises and falls by their sagitta (≤ ``SIMPLIFY_M``)
            at up to v δ/2 m/s (δ: the angle between chords, 2√(2·SIMPLIFY_M/r) on a curve
            of radius r), and ḋ ≥ −α d then needs d ≥ v δ/(2α) on the falling half. At the
            pairwise α = 0.5 that is 1.5 m at 17 m/s on a 50 m curve, more than a lane leaves
            each side, and the filter slows a car that keeps its lane to 5 m/s; at 2 it needs
            0.4 m and keeps 17 m/s (tests/control/test_road.py).
    """

    enabled: bool = True
    d_min: float = 0.1
    radius: float = 15.0
    active: float = 0.5
    span: float = 1.0
    priority: float = 1.0
    brake: float = 0.0
    follow_route: bool = True
    samples: int = 4
    alpha: float = 2.0

    def __post_init__(self) -> None:
        validate_finite(self)
        if not (self.radius > 0 and self.active >= 0 and self.span >= 0 and self.d_min >= 0):
            raise ValueError("radius must be > 0; active, span and d_min >= 0")
        if not self.priority > 0:
            raise ValueError("priority must be > 0")
        if self.brake < 0:
            raise ValueError("brake must be >= 0 (0 = the idle backup)")
        if not self.alpha > 0:
            raise ValueError("alpha must be > 0")
        if self.samples < 2:
            raise ValueError("samples must be >= 2 (the flow's two ends)")


def boundary_segments(scene_map: SceneMap | None) -> np.ndarray:
    """``[S, 2, 2]`` segments (start, end) of the boundary of the map's drivable region
    (:func:`racbf.data.drivable.drivable_region`: cracks between polygons closed), road on
    the left. Empty ``[0, 2, 2]`` without drivable polygons.
    """
    import shapely  # the [deploy] extra has it: a road needs the union of its polygons
    from shapely.geometry.polygon import orient

    area = drivable_region(scene_map)
    if area is None:
        return np.zeros((0, 2, 2))
    area = area.simplify(SIMPLIFY_M)  # drops the near-degenerate pieces unions leave
    parts = [
        g for g in shapely.get_parts(area) if isinstance(g, shapely.Polygon) and not g.is_empty
    ]
    segments = []
    for poly in parts:
        poly = orient(poly, 1.0)  # exterior CCW, holes CW: road left
        for ring in (poly.exterior, *poly.interiors):
            xy = np.asarray(ring.coords)
            segments.append(np.stack((xy[:-1], xy[1:]), 1))
    if not segments:
        return np.zeros((0, 2, 2))
    out = np.concatenate(segments)
    return out[np.linalg.norm(out[:, 1] - out[:, 0], axis=-1) > 1e-9]


def segment_joints(segments: np.ndarray) -> np.ndarray:
    """``[S, 2]`` bool: whether the boundary is convex (turns toward the road, left) at each
    segment's start and at its end, from the segment it meets there (True where none does).

    Beyond a convex joint a segment's line still bounds the road near its end (the corner of a
    road's end); beyond a reflex one (the tip of an island between two roads) it does not.
    """
    starts = {tuple(p): i for i, p in enumerate(segments[:, 0].tolist())}
    ends = {tuple(p): i for i, p in enumerate(segments[:, 1].tolist())}
    tangent = segments[:, 1] - segments[:, 0]
    nxt = np.array([starts.get(tuple(p), -1) for p in segments[:, 1].tolist()], dtype=int)
    prv = np.array([ends.get(tuple(p), -1) for p in segments[:, 0].tolist()], dtype=int)

    def left_turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] >= 0

    out = np.ones((segments.shape[0], 2), dtype=bool)
    if segments.shape[0]:
        has = prv >= 0
        out[has, 0] = left_turn(tangent[prv[has]], tangent[has])
        has = nxt >= 0
        out[has, 1] = left_turn(tangent[has], tangent[nxt[has]])
    return out


class RoadRows(NamedTuple):
    """Rows ``lg · u + offset ≥ 0`` for B agents, float64 numpy: lg ``[B, M, 2]``, offset
    ``[B, M]``, mask ``[B, M]`` bool, room ``[B, M]`` (the branch's d, m)."""

    lg: np.ndarray
    offset: np.ndarray
    mask: np.ndarray
    room: np.ndarray


def road_rows(
    states: np.ndarray,
    extents: np.ndarray,
    segments: np.ndarray,
    alpha: float,
    horizon: float,
    config: RoadConfig = RoadConfig(),
    curvature: np.ndarray | None = None,
    joints: np.ndarray | None = None,
) -> RoadRows:
    """The almost-active branch rows of h_road (module docstring) for B agents.

    Args:
        states: ``[B, 4]``; extents: ``[B, 2]``; segments: ``[S, 2, 2]`` from
            :func:`boundary_segments`; alpha: α of α(d) = α d; horizon: T of the backup flow, s;
            curvature: κ of each agent's backup arc, 1/m, left positive: ``[B]``, or ``[B, C]``
            candidate arcs of which each agent gets the rows of the one with the most room
            (h_road = the max over the backups; see :func:`backup_arcs`), the first where
            the box itself is over an edge; None: 0, the straight flow; joints: ``[S, 2]`` from
            :func:`segment_joints` (computed when None; a caller with one map caches it).
    Returns:
        :class:`RoadRows`, float64, with M = the most rows any agent uses (M = 0 when nothing
        is near; an agent's unused rows are masked), in the order segment, corner, sample.
    """
    num = states.shape[0]
    kappa = np.zeros((num, 1)) if curvature is None else np.asarray(curvature, dtype=float)
    if kappa.ndim == 1:
        kappa = kappa[:, None]
    if joints is None:
        joints = segment_joints(segments)
    candidates = kappa.shape[1]
    # every candidate arc as one more agent of a single call: index c·B + b
    every, every_extent = states, extents
    if candidates > 1:
        every = np.concatenate([states] * candidates)
        every_extent = np.concatenate([extents] * candidates)
    rows = _arc_rows(
        every,
        every_extent,
        segments,
        joints,
        alpha,
        horizon,
        config,
        kappa.T.reshape(-1),
    )
    if candidates == 1:
        return rows
    # h of each candidate: its least room over its used rows (+inf without rows, nothing
    # near); each agent gets the rows of the candidate with the most
    *picked, off = pick_arcs(*rows, candidates)  # off [B]: no candidate has room
    if not off.any():
        return RoadRows(*picked)
    # outside the safe set: where the box itself is already over an edge (its room at σ = 0,
    # the same for every candidate, < 0), the first candidate recovers
    least = _least_room(rows).reshape(candidates, num)
    now = states.copy()
    now[:, 2] = 0.0  # a standing flow: every sample at σ = 0
    rows_now = _arc_rows(now, extents, segments, joints, alpha, horizon, config, kappa[:, 0])
    over = off & (_least_room(rows_now) < 0)
    least[1:, over] = -np.inf
    pick = least.argmax(0) * num + np.arange(num)  # [B]; ties: the first
    return RoadRows(*(t[pick] for t in rows))


def _least_room(rows: RoadRows) -> np.ndarray:
    """``[B]`` each agent's least room over its used rows, +inf without any."""
    if rows.mask.shape[1] == 0:
        return np.full(rows.mask.shape[:1], np.inf)
    return np.where(rows.mask, rows.room, np.inf).min(-1)


def _arc_rows(
    states: np.ndarray,
    extents: np.ndarray,
    segments: np.ndarray,
    joints: np.ndarray,
    alpha: float,
    horizon: float,
    config: RoadConfig,
    kappa: np.ndarray,
) -> RoadRows:
    """:func:`road_rows` for one backup arc per agent, κ ``[B]`` (the compiled
    :func:`racbf.control.road_kernel.arc_rows`)."""
    states = np.ascontiguousarray(states, dtype=np.float64)
    extents = np.ascontiguousarray(extents, dtype=np.float64)
    travel, rate = _backup_travel(states[:, 2], horizon, config.brake)  # σ_e, ∂σ_e/∂v: [B]
    # only edges near some agent can give a row: the rest are dropped before the [B, S, 4K]
    # work (a roundabout has ~570 segments, of which a handful are within reach); an edge the
    # centre is already beyond (by more than half the width) belongs to another road (e.g. the
    # carriageway beside an on-ramp), not to the ego's. The braking backup looks as far ahead
    # as it travels (the idle one, the default, keeps the radius it was measured with).
    ahead = np.abs(travel) if config.brake > 0 else np.zeros_like(travel)
    near, near_joints, reach, normal, heading, tips = near_segments(
        states,
        extents,
        np.ascontiguousarray(segments, dtype=np.float64),
        np.ascontiguousarray(joints, dtype=np.bool_),
        float(config.radius),
        ahead,
    )
    return RoadRows(
        *arc_rows(
            states,
            extents,
            np.ascontiguousarray(kappa, dtype=np.float64),
            travel,
            rate,
            near,
            near_joints,
            reach,
            normal @ heading.T,  # n·e_θ [S, B], as the rows have always taken it
            tips,
            _fractions(config.samples),
            _fractions(TIP_SAMPLES),
            float(alpha),
            float(config.d_min),
            float(config.radius),
            float(config.active),
            float(config.span),
        )
    )


@functools.cache
def _fractions(samples: int) -> np.ndarray:
    """``[K]`` the samples' fractions f of the flow's length, evenly in [0, 1]."""
    fraction = np.linspace(0.0, 1.0, samples)
    fraction.flags.writeable = False
    return fraction


def route_curvature(
    route: Route, states: np.ndarray, horizon: float, config: RoadConfig = RoadConfig()
) -> np.ndarray:
    """``[B]`` κ of each agent's backup arc: the route's mean curvature over the flow's
    length, (ψ(s + σ_e) − ψ(s)) / σ_e with s the agent's projection on the route and ψ its
    unwrapped heading (left positive; backwards along the route for σ_e < 0). σ_e is taken at
    least ``MIN_CURVE_SPAN_M`` long and |κ| at most ``MAX_CURVATURE``; 0 without
    ``config.follow_route``."""
    if not config.follow_route:
        return np.zeros(states.shape[0])
    travel, _ = _backup_travel(states[:, 2], horizon, config.brake)
    span = np.where(travel < 0, -1.0, 1.0) * np.maximum(np.abs(travel), MIN_CURVE_SPAN_M)
    s, _, _ = route.project(states[:, :2])
    turn = route.heading_at(s + span) - route.heading_at(s)
    return np.clip(turn / span, -MAX_CURVATURE, MAX_CURVATURE)


def backup_arcs(
    route: Route, states: np.ndarray, horizon: float, config: RoadConfig = RoadConfig()
) -> np.ndarray:
    """``[B, C]`` the candidate backup arcs' κ for :func:`road_rows`: the straight flow, and
    with ``config.follow_route`` the route's (:func:`route_curvature`)."""
    straight = np.zeros((states.shape[0], 1))
    if not config.follow_route:
        return straight
    points, xy = np.asarray(route.points), np.asarray(states)[:, :2]
    if points.dtype == np.float64 and xy.dtype == np.float64:  # one compiled pass
        travel, _ = _backup_travel(states[:, 2], horizon, config.brake)
        mid, heading = route.heading_knots
        return route_arcs(
            np.ascontiguousarray(points),
            route.arc_length,
            mid,
            heading,
            np.ascontiguousarray(xy),
            np.ascontiguousarray(travel, dtype=np.float64),
            MIN_CURVE_SPAN_M,
            MAX_CURVATURE,
        )
    return np.concatenate((straight, route_curvature(route, states, horizon, config)[:, None]), 1)


def _backup_travel(
    speed: np.ndarray, horizon: float, brake: float
) -> tuple[np.ndarray, np.ndarray]:
    """σ_e and ∂σ_e/∂v ``[B]`` of the backup (module docstring): idle for ``horizon`` s when
    ``brake`` is 0, else braking at ``brake`` m/s² to a stop (either direction of travel)."""
    if brake == 0:
        return speed * horizon, np.full_like(speed, horizon)
    return speed * np.abs(speed) / (2 * brake), np.abs(speed) / brake
