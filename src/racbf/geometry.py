"""Oriented rectangles and their exact signed distance (paper Sec. V-A, d_min).

Two vehicle boxes A (agent i) and B (agent j) with centres c_i, c_j intersect iff
q = c_i − c_j lies in the Minkowski sum P = A₀ ⊕ B₀ of the centred boxes (boxes are centrally
symmetric, so −A₀ = A₀). The signed distance between the boxes is the signed distance of the
point q to the convex polygon P: the Euclidean distance when apart, minus the penetration depth
(smallest separating translation) when they overlap. P is an octagon whose edge normals are the
four face normals of each box; it only depends on the two headings and extents.

For a point q, let sₖ = nₖ·q − σₖ be its signed offset from edge line k (unit outward normal
nₖ, support σₖ) and λₖ its coordinate along edge k. Then

    sd(q) = maxₖ sₖ                                       if q ∈ P (all sₖ ≤ 0),
    sd(q) = minₖ sqrt(sₖ² + (λₖ − clamp(λₖ, 0, ℓₖ))²)      otherwise,

Its gradient in q is the unit contact normal n*. The closest boundary point c = q − sd·n*
splits as c = α + β with α ∈ A₀, β ∈ B₀ (edges of P are faces of one box swept along a corner of
the other); turning box i about its centre moves α to α + dθ α⊥, so ∂sd/∂θ_i = −n*·α⊥ and
likewise ∂sd/∂θ_j = −n*·β⊥ (rigid-body derivative of the distance).

torch is imported inside the torch functions, not at module level: data preparation uses
the numpy functions only (:func:`wrap_angle`, :func:`arctan2`, :func:`box_corners_np`), and a
Ray worker that prepares data should not pay the seconds that importing torch takes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

import numpy as np

if TYPE_CHECKING:
    import torch

HALF_PI = math.pi / 2
_CORNER_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))  # CCW from front-left

Angle = TypeVar("Angle", np.ndarray, "torch.Tensor", float)


def wrap_angle(angle: Angle) -> Angle:
    """Wrap angles to [-π, π) (numpy arrays, torch tensors and floats alike)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def arctan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.arctan2(y, x)`` whose bytes do not depend on where the arrays lie in memory.

    numpy's AVX-512 ``arctan2`` (also ``exp``, ``log``, ``tan``, ``power``, ...) checks the
    operands against the output for overlap over stride × length bytes, which for a strided
    view reaches past its last element: when the output happens to be allocated right after
    the viewed array it falls back to libm's ``atan2``, 1 ulp apart on some inputs, so the
    same file gave other bytes in another process. Contiguous operands make the check exact.
    """
    return np.arctan2(np.ascontiguousarray(y), np.ascontiguousarray(x))


def box_corners_np(states: np.ndarray, extent: np.ndarray) -> np.ndarray:
    """Corners ``[..., 4, 2]`` of boxes at ``states [..., ≥4]`` (x, y, v, θ) with
    ``extent [..., 2]`` (length, width), counter-clockwise from front-left (numpy twin of
    :func:`box_corners`)."""
    states = np.asarray(states, dtype=np.float64)
    half = 0.5 * np.broadcast_to(np.asarray(extent, dtype=np.float64), states.shape[:-1] + (2,))
    c, s = np.cos(states[..., 3]), np.sin(states[..., 3])
    local = np.array(_CORNER_SIGNS) * half[..., None, :]  # [..., 4, 2]
    x = states[..., None, 0] + c[..., None] * local[..., 0] - s[..., None] * local[..., 1]
    y = states[..., None, 1] + s[..., None] * local[..., 0] + c[..., None] * local[..., 1]
    return np.stack([x, y], -1)


def rotation(theta: torch.Tensor) -> torch.Tensor:
    """R(θ): ``[...] -> [..., 2, 2]``."""
    import torch

    c, s = torch.cos(theta), torch.sin(theta)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


def box_corners(center: torch.Tensor, heading: torch.Tensor, extent: torch.Tensor) -> torch.Tensor:
    """Corners of oriented boxes, counter-clockwise from front-left.

    Args:
        center: ``[..., 2]``; heading: ``[...]``; extent: ``[..., 2]`` (length, width).
    Returns:
        ``[..., 4, 2]``.
    """
    import torch

    half = 0.5 * extent
    signs = torch.tensor(_CORNER_SIGNS, dtype=center.dtype, device=center.device)
    local = signs * half.unsqueeze(-2)
    return center.unsqueeze(-2) + local @ rotation(heading).transpose(-1, -2)


@dataclass(frozen=True)
class Octagon:
    """The Minkowski sum P = A₀ ⊕ B₀ as 8 edges, counter-clockwise, in the world frame.

    Edge k runs from ``start[..., k, :]`` along unit ``tangent`` for ``length``; ``normal`` is its
    unit outward normal and ``support`` = normal·start. ``start = start_i + start_j`` splits each
    start vertex into its box-i and box-j corners; even edges are faces of box i (box i's part moves
    along them), odd edges faces of box j. All ``[..., 8, 2]`` or ``[..., 8]``.
    """

    start: torch.Tensor
    tangent: torch.Tensor
    normal: torch.Tensor
    support: torch.Tensor
    length: torch.Tensor
    start_i: torch.Tensor
    start_j: torch.Tensor


def minkowski_octagon(
    heading_i: torch.Tensor, heading_j: torch.Tensor, extent_i: torch.Tensor, extent_j: torch.Tensor
) -> Octagon:
    """Build P = box_i ⊕ box_j (centred) for headings ``[...]`` and extents ``[..., 2]``.

    In box i's frame the edge normals are at angles 0, φ, 90°, 90°+φ, ... with
    φ = (θ_j − θ_i) mod 90°; box j seen at φ instead of θ_j − θ_i has its length and width
    swapped when the quarter-turn count is odd.
    """
    import torch

    psi = heading_j - heading_i
    quarter = torch.floor(psi / HALF_PI)
    phi = psi - quarter * HALF_PI
    odd = torch.remainder(quarter, 2.0) == 1.0
    a, b = 0.5 * extent_i[..., 0], 0.5 * extent_i[..., 1]
    aj, bj = 0.5 * extent_j[..., 0], 0.5 * extent_j[..., 1]
    a2, b2 = torch.where(odd, bj, aj), torch.where(odd, aj, bj)
    c, s = torch.cos(phi), torch.sin(phi)

    def rot_phi(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return c * x - s * y, s * x + c * y

    # vertex U_k lies between normals k and k+1 (box-i frame); U_{k+4} = −U_k
    bx0, by0 = rot_phi(a2, -b2)
    bx1, by1 = rot_phi(a2, b2)
    bx3, by3 = rot_phi(-a2, b2)
    ax = torch.stack((a, a, -a, -a), -1)
    ay = torch.stack((b, b, b, b), -1)
    bx = torch.stack((bx0, bx1, bx1, bx3), -1)
    by = torch.stack((by0, by1, by1, by3), -1)

    def symmetric(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return torch.stack((torch.cat((x, -x), -1), torch.cat((y, -y), -1)), -1)  # [..., 8, 2]

    part_i, part_j = symmetric(ax, ay), symmetric(bx, by)
    verts = part_i + part_j
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    nx = torch.stack((one, c, zero, -s), -1)
    ny = torch.stack((zero, s, one, c), -1)
    normals = torch.stack((torch.cat((nx, -nx), -1), torch.cat((ny, -ny), -1)), -1)
    rot = rotation(heading_i).unsqueeze(-3)  # [..., 1, 2, 2]
    verts = (rot @ verts.unsqueeze(-1)).squeeze(-1)
    normals = (rot @ normals.unsqueeze(-1)).squeeze(-1)
    start = torch.roll(verts, 1, dims=-2)  # edge k runs U_{k-1} -> U_k
    start_i = torch.roll((rot @ part_i.unsqueeze(-1)).squeeze(-1), 1, dims=-2)
    edge = verts - start
    length = torch.linalg.vector_norm(edge, dim=-1)
    # tangent is the normal turned by +90° (counter-clockwise polygon), also for zero-length edges
    tangent = torch.stack((-normals[..., 1], normals[..., 0]), -1)
    support = (normals * verts).sum(-1)
    return Octagon(
        start=start,
        tangent=tangent,
        normal=normals,
        support=support,
        length=length,
        start_i=start_i,
        start_j=start - start_i,
    )


@dataclass(frozen=True)
class Contact:
    """Signed distance and its first-order data for a batch of points ``[...]``.

    Attributes:
        sd: ``[...]`` signed distance (negative = penetration depth).
        normal: ``[..., 2]`` unit contact normal n* = ∂sd/∂q.
        witness_i, witness_j: ``[..., 2]`` the box-i and box-j parts α, β of the closest
            boundary point c = α + β of P.
    """

    sd: torch.Tensor
    normal: torch.Tensor
    witness_i: torch.Tensor
    witness_j: torch.Tensor

    def heading_derivatives(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(∂sd/∂θ_i, ∂sd/∂θ_j) = (−n*·α⊥, −n*·β⊥) at fixed q, ``[...]`` each."""
        n, a, b = self.normal, self.witness_i, self.witness_j
        return (
            n[..., 0] * a[..., 1] - n[..., 1] * a[..., 0],
            n[..., 0] * b[..., 1] - n[..., 1] * b[..., 0],
        )


def signed_distance_to_octagon(point: torch.Tensor, octagon: Octagon) -> Contact:
    """Signed distance of points ``[..., 2]`` to octagons with the same leading dims."""
    rel = point.unsqueeze(-2) - octagon.start  # [..., 8, 2]
    offset = (rel * octagon.normal).sum(-1)
    along = (rel * octagon.tangent).sum(-1)
    return signed_distance_from_edge_coordinates(offset, along, octagon)


_BOX_I_EDGE = (True, False) * 4  # even edges are faces of box i


def signed_distance_from_edge_coordinates(
    offset: torch.Tensor, along: torch.Tensor, octagon: Octagon
) -> Contact:
    """Contact data from the edge coordinates ``offset``, ``along`` ``[..., K, 8]`` of K points.

    The octagon's fields broadcast against the sample axis K (they carry ``[..., 1, 8, ...]``).
    """
    import torch

    clamped = torch.minimum(torch.clamp(along, min=0.0), octagon.length)
    beyond = along - clamped
    dist_sq = offset * offset + beyond * beyond
    outside_sq, k_out = dist_sq.min(-1)
    inside, k_in = offset.max(-1)
    is_out = inside > 0.0
    dist = torch.sqrt(outside_sq.clamp(min=torch.finfo(offset.dtype).tiny))
    sd = torch.where(is_out, dist, inside)
    k = torch.where(is_out, k_out, k_in).unsqueeze(-1)
    s_k = offset.gather(-1, k)
    e_k = torch.where(is_out.unsqueeze(-1), beyond.gather(-1, k), torch.zeros_like(s_k))
    n_k = _gather_edges(octagon.normal, k)
    t_k = _gather_edges(octagon.tangent, k)
    raw = s_k * n_k + e_k * t_k  # q − c
    scale = torch.where(is_out, dist, torch.ones_like(dist)).unsqueeze(-1)
    normal = torch.where(is_out.unsqueeze(-1), raw / scale, n_k)
    slide = clamped.gather(-1, k) * t_k  # c − start_k
    on_box_i = torch.tensor(_BOX_I_EDGE, device=k.device)[k]  # [..., K, 1]
    witness_i = _gather_edges(octagon.start_i, k) + torch.where(on_box_i, slide, 0.0)
    witness_j = _gather_edges(octagon.start_j, k) + torch.where(on_box_i, 0.0, slide)
    return Contact(sd=sd, normal=normal, witness_i=witness_i, witness_j=witness_j)


def _gather_edges(field: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Pick edge ``k [..., K, 1]`` of ``field [..., 1 or K, 8, 2]`` -> ``[..., K, 2]``."""
    expanded = field.expand(*k.shape[:-1], 8, 2)
    idx = k.unsqueeze(-1).expand(*k.shape[:-1], 1, 2)
    return expanded.gather(-2, idx).squeeze(-2)


def box_signed_distance(
    center_i: torch.Tensor,
    heading_i: torch.Tensor,
    extent_i: torch.Tensor,
    center_j: torch.Tensor,
    heading_j: torch.Tensor,
    extent_j: torch.Tensor,
) -> torch.Tensor:
    """Signed distance between oriented boxes (negative = penetration depth). ``[...]``."""
    octagon = minkowski_octagon(heading_i, heading_j, extent_i, extent_j)
    return signed_distance_to_octagon(center_i - center_j, octagon).sd
