"""Road-boundary CBFs: affine rows that keep the ego's box inside the map's drivable area.

The drivable area is the map's drivable region (:mod:`racbf.data.drivable`: the union of its
drivable polygons, cracks between them closed); its boundary is cut into straight
segments, oriented so the road lies to the left (outward normal n on the right). Near the ego each
segment is taken as its half-plane, with the signed room d = −n·(q − a) − d̲ of a point q (a: the
segment's start; d > 0 inside). Along a straight backup flow (θ constant) a box corner c_k moves
as q_k = p + σ e_θ + R(θ) c_k, σ the distance travelled, and since d is affine in σ and σ is
monotone, its least value over the flow is at σ = 0 or at the flow's end σ_e. So

    h_road = min over segments s, corners k, σ ∈ {0, σ_e} of d_s(q_k(σ)).

Two backups (``RoadConfig.brake``):

* idle (``brake`` = 0, the pairwise barrier's, :mod:`racbf.barrier`): v constant for T s,
  σ_e = vT. NOT forward invariant for an edge across the path (a merge lane's end): on such
  an edge at h_road = 0, ḣ ≥ −α h needs a ≤ −v/T, beyond the input box (−9 m/s²) above 9 m/s,
  and h_road ≥ 0 does not mean the car can stop in time (v²/2b > vT above 2bT = 18 m/s).
* braking (``brake`` = b > 0): a = −b until the car stands, then stands; σ_e = v|v|/2b. The
  car at σ_e stays there, so h_road ≥ 0 means this backup keeps the box inside every near
  edge's half-plane for all time, along or across the lane, and applying it (a = −b, ω = 0,
  in the box for b ≤ 9) gives ḣ_road ≥ 0 on every branch: the rows are feasible on their own.

a minimum of smooth branches. Like the heading kink (:mod:`racbf.control.filter`), the
nonsmooth-CBF condition L_g d·u + L_f d + α d ≥ 0 is imposed for every *almost active* branch:
the branches within ``active`` metres of each segment's least one, whose point projects onto
the segment (± ``span`` m; the segment's line beyond its ends is not a road edge; for a flow
that carries the corner across the segment's line, the point where it crosses), of segments
the box centre is not already beyond (those edges belong to another road, e.g. the carriageway
beside an on-ramp). The rows
belong to the ego alone (a static boundary has no other agent to share with):

    ∂d/∂v = −(∂σ/∂v) n·e_θ,   ∂d/∂θ = −n·(σ e_θ⊥ + R(θ) c_k⊥),   L_f d = −v n·e_θ,

with ∂σ_e/∂v = T (idle) or |v|/b (braking).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import shapely
import torch
from shapely.geometry.polygon import orient

from racbf.config import validate_finite
from racbf.data.drivable import drivable_region
from racbf.data.scene import SceneMap

SIMPLIFY_M = 0.05  # the boundary is simplified to this tolerance, m


@dataclass(frozen=True)
class RoadConfig:
    """Road-boundary rows.

    Attributes:
        enabled: add the rows wherever the policy has a map.
        d_min: d̲, room kept between the box and the edge, m.
        radius: segments farther than this (plus σ_e for the braking backup) from the ego's
            centre are ignored, m.
        active: branches within this of a segment's least d get rows (almost active), m.
        span: a branch counts where its point projects onto the segment ± this, m.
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
    """

    enabled: bool = True
    d_min: float = 0.1
    radius: float = 15.0
    active: float = 0.5
    span: float = 1.0
    priority: float = 1.0
    brake: float = 0.0

    def __post_init__(self) -> None:
        validate_finite(self)
        if not (self.radius > 0 and self.active >= 0 and self.span >= 0 and self.d_min >= 0):
            raise ValueError("radius must be > 0; active, span and d_min >= 0")
        if not self.priority > 0:
            raise ValueError("priority must be > 0")
        if self.brake < 0:
            raise ValueError("brake must be >= 0 (0 = the idle backup)")


def boundary_segments(scene_map: SceneMap | None) -> np.ndarray:
    """``[S, 2, 2]`` segments (start, end) of the boundary of the map's drivable region
    (:func:`racbf.data.drivable.drivable_region`: cracks between polygons closed), road on
    the left. Empty ``[0, 2, 2]`` without drivable polygons.
    """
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
        :class:`RoadRows`, float64, with M = the most rows any agent uses (M = 0 when nothing
        is near; an agent's unused rows are masked), in the order segment, corner, σ.
    """
    num = states.shape[0]
    pos, half_w = states[:, :2], extents[:, 1] / 2
    speed, theta = states[:, 2], states[:, 3]
    travel, rate = _backup_travel(speed, horizon, config.brake)  # σ_e, ∂σ_e/∂v: [B]
    if segments.shape[0]:
        # only edges near some agent can give a row: the rest are dropped before the [B, S, 8]
        # work (a roundabout has ~570 segments, of which a handful are within reach)
        start, end = segments[:, 0], segments[:, 1]
        centre_gap = np.linalg.norm(pos[:, None] - _closest_points(pos, start, end), axis=-1)
        # an edge the centre is already beyond (by more than half the width) belongs to another
        # road (e.g. the carriageway beside an on-ramp), not to the ego's
        facing = _centre_room(pos, start, end) >= -half_w[:, None]
        # the braking backup looks as far ahead as it travels (the idle one, the default, keeps
        # the radius it was measured with)
        ahead = config.radius + (np.abs(travel) if config.brake > 0 else 0.0)
        reach = facing & (centre_gap <= np.broadcast_to(ahead, speed.shape)[:, None])  # [B, S]
        keep = reach.any(0)
        segments, reach = segments[keep], reach[:, keep]
    if segments.shape[0] == 0:
        empty = torch.zeros(num, 0, dtype=torch.float64)
        return RoadRows(torch.zeros(num, 0, 2, dtype=torch.float64), empty, empty.bool(), empty)
    start, end = segments[:, 0], segments[:, 1]  # [S, 2]
    length = np.linalg.norm(end - start, axis=-1)
    tangent = (end - start) / length[:, None]
    normal = np.stack((tangent[:, 1], -tangent[:, 0]), -1)  # outward (road on the left)
    heading = np.stack((np.cos(theta), np.sin(theta)), -1)  # [B, 2]
    across = np.stack((-np.sin(theta), np.cos(theta)), -1)
    half_l = extents[:, 0] / 2
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)  # corners, body frame
    body = signs[None] * np.stack((half_l, half_w), -1)[:, None]  # [B, 4, 2]
    corner = body[..., :1] * heading[:, None] + body[..., 1:] * across[:, None]  # R c_k
    corner_turn = body[..., :1] * across[:, None] - body[..., 1:] * heading[:, None]  # R c_k⊥
    sigma = np.stack((np.zeros(num), travel), -1)  # [B, 2]: the flow's start and end
    # points [B, 4 corners, 2 σ, 2] and their θ-derivatives
    point = (
        pos[:, None, None] + sigma[:, None, :, None] * heading[:, None, None] + corner[:, :, None]
    )
    point_turn = sigma[:, None, :, None] * across[:, None, None] + corner_turn[:, :, None]
    point = point.reshape(num, 8, 2)
    point_turn = point_turn.reshape(num, 8, 2)
    # ∂σ/∂v per branch [B, 8], matching the reshape (corner-major)
    rate8 = np.tile(np.stack((np.zeros(num), rate), -1), (1, 4))
    rel = point[:, None] - start[None, :, None]  # [B, S, 8, 2]
    room = -(rel * normal[None, :, None]).sum(-1) - config.d_min  # [B, S, 8]
    along = (rel * tangent[None, :, None]).sum(-1)
    # where the flow carries a corner across a segment's line (room ≥ 0 at σ = 0, < 0 at σ_e),
    # the branch counts only if the crossing lies on the segment: a flow passing beside a short
    # edge's end crosses its line, not the edge
    room_start, room_end = room[..., 0::2], room[..., 1::2]  # [B, S, 4 corners]
    crosses = (room_start >= 0) & (room_end < 0)
    fraction = np.where(crosses, room_start / np.where(crosses, room_start - room_end, 1.0), 1.0)
    along_end = along[..., 1::2].copy()
    along_end[crosses] = (along[..., 0::2] + fraction * (along[..., 1::2] - along[..., 0::2]))[
        crosses
    ]
    along_at = np.stack((along[..., 0::2], along_end), -1).reshape(along.shape)
    on_span = (along_at >= -config.span) & (along_at <= length[None, :, None] + config.span)
    near = reach[..., None] & on_span & (room <= config.radius)
    least = np.where(near, room, np.inf).min(-1, keepdims=True)
    used = near & (room <= least + config.active)
    n_dot_e = normal @ heading.T  # [S, B]
    d_speed = -rate8[:, None] * n_dot_e.T[:, :, None]  # [B, S, 8]
    d_turn = -(point_turn[:, None] * normal[None, :, None]).sum(-1)
    lf = np.broadcast_to(-(speed[:, None] * n_dot_e.T)[..., None], room.shape)
    offset = lf + alpha * room
    lg = np.stack((d_speed, d_turn), -1)
    return _compact(used.reshape(num, -1), lg.reshape(num, -1, 2), offset, room)


def _backup_travel(
    speed: np.ndarray, horizon: float, brake: float
) -> tuple[np.ndarray, np.ndarray]:
    """σ_e and ∂σ_e/∂v ``[B]`` of the backup (module docstring): idle for ``horizon`` s when
    ``brake`` is 0, else braking at ``brake`` m/s² to a stop (either direction of travel)."""
    if brake == 0:
        return speed * horizon, np.full_like(speed, horizon)
    return speed * np.abs(speed) / (2 * brake), np.abs(speed) / brake


def _compact(used: np.ndarray, lg: np.ndarray, offset: np.ndarray, room: np.ndarray) -> RoadRows:
    """The used branch rows ``[B, S·8]`` moved to the front (in order), padded to the most any
    agent uses: the QP never walks the unused ones."""
    num = used.shape[0]
    order = np.argsort(~used, axis=1, kind="stable")[:, : int(used.sum(1).max(initial=0))]
    mask = np.take_along_axis(used, order, 1)

    def pick(values: np.ndarray, fill: float) -> torch.Tensor:
        flat = values.reshape(num, used.shape[1], -1)
        taken = np.take_along_axis(flat, order[..., None], 1)
        taken = np.where(mask[..., None], taken, fill).reshape(
            num, order.shape[1], *values.shape[2:]
        )
        return torch.from_numpy(np.ascontiguousarray(taken, dtype=np.float64))

    return RoadRows(
        lg=pick(lg, 0.0),
        offset=pick(offset.reshape(num, -1), 0.0),
        mask=torch.from_numpy(mask),
        room=pick(room.reshape(num, -1), np.inf),
    )


def _centre_room(pos: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """``[B, S]`` the signed room of each centre ``[B, 2]`` over each segment's line (> 0 on the
    road's side)."""
    tangent = (end - start) / np.linalg.norm(end - start, axis=-1)[:, None]
    normal = np.stack((tangent[:, 1], -tangent[:, 0]), -1)
    return -((pos[:, None] - start[None]) * normal[None]).sum(-1)


def _closest_points(pos: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """``[B, S, 2]`` the point of each segment nearest each position ``[B, 2]``."""
    seg = end - start
    t = ((pos[:, None] - start[None]) * seg[None]).sum(-1) / (seg * seg).sum(-1)[None]
    return start[None] + np.clip(t, 0.0, 1.0)[..., None] * seg[None]
