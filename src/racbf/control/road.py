"""Road-boundary CBFs: affine rows that keep the ego's box inside the map's drivable area.

The drivable area is the union of the map's drivable polygons; its boundary is cut into straight
segments, oriented so the road lies to the left (outward normal n on the right). Near the ego each
segment is taken as its half-plane, with the signed room d = −n·(q − a) − d̲ of a point q (a: the
segment's start; d > 0 inside). Under the same idle backup flow as the pairwise barrier
(:mod:`racbf.barrier`: v, θ constant for T seconds) a box corner c_k moves as
q_k(τ) = p + vτ e_θ + R(θ) c_k, and since d is affine in τ along the flow its least value over
[0, T] is at τ = 0 or τ = T. So

    h_road = min over segments s, corners k, τ ∈ {0, T} of d_s(q_k(τ)),

a minimum of smooth branches. Like the heading kink (:mod:`racbf.control.filter`), the
nonsmooth-CBF condition L_g d·u + L_f d + α d ≥ 0 is imposed for every *almost active* branch:
the branches within ``active`` metres of each segment's least one, whose point projects onto
the segment (± ``span`` m; the segment's line beyond its ends is not a road edge), of segments
the box centre is not already beyond (those edges belong to another road, e.g. the carriageway
beside an on-ramp). The rows
belong to the ego alone (a static boundary has no other agent to share with):

    ∂d/∂v = −τ n·e_θ,   ∂d/∂θ = −n·(vτ e_θ⊥ + R(θ) c_k⊥),   L_f d = −v n·e_θ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import shapely
import torch
from shapely.geometry.polygon import orient

from racbf.config import validate_finite
from racbf.data.scene import SceneMap

MIN_HOLE_M2 = 1.0  # holes of the drivable area smaller than this are gaps between polygons
SIMPLIFY_M = 0.05  # the boundary is simplified to this tolerance, m


@dataclass(frozen=True)
class RoadConfig:
    """Road-boundary rows.

    Attributes:
        enabled: add the rows wherever the policy has a map.
        d_min: d̲, room kept between the box and the edge, m.
        radius: segments farther than this from the ego's centre are ignored, m.
        active: branches within this of a segment's least d get rows (almost active), m.
        span: a branch counts where its point projects onto the segment ± this, m.
        priority: the rows enter the QP multiplied by this (same constraint set, ℓ1 slack
            penalty ρ·priority): < 1 makes the filter give up road room before it gives up a
            collision row when both cannot hold. 1 by default: on the 12 simulated scenarios
            0.1 turned 2 highway collisions into 44–77 % of the rollout off road, 0.5 changed
            nothing (``bench/experiments/filter_weights.py``).
    """

    enabled: bool = True
    d_min: float = 0.1
    radius: float = 15.0
    active: float = 0.5
    span: float = 1.0
    priority: float = 1.0

    def __post_init__(self) -> None:
        validate_finite(self)
        if not (self.radius > 0 and self.active >= 0 and self.span >= 0 and self.d_min >= 0):
            raise ValueError("radius must be > 0; active, span and d_min >= 0")
        if not self.priority > 0:
            raise ValueError("priority must be > 0")


def boundary_segments(scene_map: SceneMap | None) -> np.ndarray:
    """``[S, 2, 2]`` segments (start, end) of the drivable area's boundary, road on the left.

    Empty ``[0, 2, 2]`` without drivable polygons.
    """
    polygons = [
        shapely.make_valid(shapely.Polygon(p))
        for p in (scene_map.drivable_areas if scene_map is not None else [])
        if len(p) >= 3
    ]
    area = shapely.union_all(polygons) if polygons else shapely.Polygon()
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


class RoadRows(NamedTuple):
    """Rows ``lg · u + offset ≥ 0`` for B agents: lg ``[B, M, 2]``, offset ``[B, M]``, mask
    ``[B, M]`` bool, room ``[B, M]`` (the branch's d, m)."""

    lg: torch.Tensor
    offset: torch.Tensor
    mask: torch.Tensor
    room: torch.Tensor


def road_rows(
    states: np.ndarray,
    extents: np.ndarray,
    segments: np.ndarray,
    alpha: float,
    horizon: float,
    config: RoadConfig = RoadConfig(),
) -> RoadRows:
    """The almost-active branch rows of h_road (module docstring) for B agents.

    Args:
        states: ``[B, 4]``; extents: ``[B, 2]``; segments: ``[S, 2, 2]`` from
            :func:`boundary_segments`; alpha: α of α(d) = α d; horizon: T of the backup flow, s.
    Returns:
        :class:`RoadRows` with M = S·8 rows per agent (all masked when nothing is near), float64.
    """
    num = states.shape[0]
    if segments.shape[0] == 0:
        empty = torch.zeros(num, 0, dtype=torch.float64)
        return RoadRows(torch.zeros(num, 0, 2, dtype=torch.float64), empty, empty.bool(), empty)
    start, end = segments[:, 0], segments[:, 1]  # [S, 2]
    length = np.linalg.norm(end - start, axis=-1)
    tangent = (end - start) / length[:, None]
    normal = np.stack((tangent[:, 1], -tangent[:, 0]), -1)  # outward (road on the left)
    pos, speed, theta = states[:, :2], states[:, 2], states[:, 3]
    heading = np.stack((np.cos(theta), np.sin(theta)), -1)  # [B, 2]
    across = np.stack((-np.sin(theta), np.cos(theta)), -1)
    half_l, half_w = extents[:, 0] / 2, extents[:, 1] / 2
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)  # corners, body frame
    body = signs[None] * np.stack((half_l, half_w), -1)[:, None]  # [B, 4, 2]
    corner = body[..., :1] * heading[:, None] + body[..., 1:] * across[:, None]  # R c_k
    corner_turn = body[..., :1] * across[:, None] - body[..., 1:] * heading[:, None]  # R c_k⊥
    tau = np.array([0.0, horizon])
    # points [B, 4 corners, 2 τ, 2] and their θ-derivatives
    point = (
        pos[:, None, None]
        + speed[:, None, None, None] * tau[None, None, :, None] * heading[:, None, None]
        + corner[:, :, None]
    )
    point_turn = (
        speed[:, None, None, None] * tau[None, None, :, None] * across[:, None, None]
        + corner_turn[:, :, None]
    )
    point = point.reshape(num, 8, 2)
    point_turn = point_turn.reshape(num, 8, 2)
    tau8 = np.tile(tau, 4)  # [8] matching the reshape (corner-major)
    rel = point[:, None] - start[None, :, None]  # [B, S, 8, 2]
    room = -(rel * normal[None, :, None]).sum(-1) - config.d_min  # [B, S, 8]
    along = (rel * tangent[None, :, None]).sum(-1)
    centre_gap = np.linalg.norm(pos[:, None] - _closest_points(pos, start, end), axis=-1)
    on_span = (along >= -config.span) & (along <= length[None, :, None] + config.span)
    # an edge the centre is already beyond (by more than half the width) belongs to another
    # road (e.g. the carriageway beside an on-ramp), not to the ego's
    centre_room = -((pos[:, None] - start[None]) * normal[None]).sum(-1)  # [B, S]
    facing = centre_room >= -half_w[:, None]
    near = (facing & (centre_gap <= config.radius))[..., None] & on_span & (room <= config.radius)
    least = np.where(near, room, np.inf).min(-1, keepdims=True)
    used = near & (room <= least + config.active)
    n_dot_e = normal @ heading.T  # [S, B]
    d_speed = -tau8[None, None] * n_dot_e.T[:, :, None]  # [B, S, 8]
    d_turn = -(point_turn[:, None] * normal[None, :, None]).sum(-1)
    lf = np.broadcast_to(-(speed[:, None] * n_dot_e.T)[..., None], room.shape)
    offset = lf + alpha * room
    lg = np.stack((d_speed, d_turn), -1).reshape(num, -1, 2)
    as_t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))
    return RoadRows(
        lg=as_t(np.where(used.reshape(num, -1)[..., None], lg, 0.0)),
        offset=as_t(np.where(used, offset, 0.0).reshape(num, -1)),
        mask=torch.from_numpy(used.reshape(num, -1)),
        room=as_t(np.where(used, room, np.inf).reshape(num, -1)),
    )


def _closest_points(pos: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """``[B, S, 2]`` the point of each segment nearest each position ``[B, 2]``."""
    seg = end - start
    t = ((pos[:, None] - start[None]) * seg[None]).sum(-1) / (seg * seg).sum(-1)[None]
    return start[None] + np.clip(t, 0.0, 1.0)[..., None] * seg[None]
