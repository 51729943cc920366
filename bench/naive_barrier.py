"""The naive baseline for bench/barrier.py: how one would first write h and its gradients.

Explicit rollout of the idle flow (Euler, one step at a time), box corners at every sample,
distance from the 32 corner-to-edge distances of the two boxes, penetration from the separating
axis theorem over the 8 face normals, soft-min and saturation, and gradients by autograd.
Vectorised over pairs (a Python loop per pair would be a strawman).
"""

from __future__ import annotations

import torch

from racbf.barrier import BarrierConfig
from racbf.geometry import box_corners


def _point_segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ab = b - a
    t = (((p - a) * ab).sum(-1) / (ab * ab).sum(-1)).clamp(0.0, 1.0)
    return torch.linalg.vector_norm(p - (a + t.unsqueeze(-1) * ab), dim=-1)


def _box_signed_distance(ca: torch.Tensor, cb: torch.Tensor) -> torch.Tensor:
    """Corners ``[P, 4, 2]`` each -> signed distance ``[P]``."""
    ea, eb = torch.roll(ca, -1, -2), torch.roll(cb, -1, -2)
    # corners of a against edges of b, and the other way round: [P, 4, 4]
    d_ab = _point_segment_distance(ca[:, :, None], cb[:, None], eb[:, None])
    d_ba = _point_segment_distance(cb[:, :, None], ca[:, None], ea[:, None])
    dist = torch.minimum(d_ab.flatten(1).min(-1).values, d_ba.flatten(1).min(-1).values)
    edges = torch.cat((ea - ca, eb - cb), 1)  # [P, 8, 2]
    normals = torch.stack((edges[..., 1], -edges[..., 0]), -1)
    normals = normals / torch.linalg.vector_norm(normals, dim=-1, keepdim=True)
    pa = torch.einsum("pkd,pnd->pkn", ca, normals)
    pb = torch.einsum("pkd,pnd->pkn", cb, normals)
    overlap = torch.minimum(
        pa.max(1).values - pb.min(1).values, pb.max(1).values - pa.min(1).values
    )
    depth = overlap.min(-1).values
    return torch.where(depth > 0, -depth, dist)


def naive_barrier(
    xi: torch.Tensor,
    xj: torch.Tensor,
    ei: torch.Tensor,
    ej: torch.Tensor,
    config: BarrierConfig | None = None,
) -> torch.Tensor:
    """h ``[P]`` from states ``[P, 4]`` and extents ``[P, 2]`` by explicit rollout."""
    config = config or BarrierConfig()
    steps = round(config.horizon / config.dt)
    d = []
    for _ in range(steps + 1):
        ca = box_corners(xi[:, :2], xi[:, 3], ei)
        cb = box_corners(xj[:, :2], xj[:, 3], ej)
        d.append(_box_signed_distance(ca, cb) - config.d_min)
        xi = xi + config.dt * torch.stack(
            (
                xi[:, 2] * torch.cos(xi[:, 3]),
                xi[:, 2] * torch.sin(xi[:, 3]),
                torch.zeros_like(xi[:, 0]),
                torch.zeros_like(xi[:, 0]),
            ),
            -1,
        )
        xj = xj + config.dt * torch.stack(
            (
                xj[:, 2] * torch.cos(xj[:, 3]),
                xj[:, 2] * torch.sin(xj[:, 3]),
                torch.zeros_like(xj[:, 0]),
                torch.zeros_like(xj[:, 0]),
            ),
            -1,
        )
    d = torch.stack(d, -1)
    h_raw = -torch.logsumexp(-config.softmin_kappa * d, -1) / config.softmin_kappa
    s = config.saturation
    return s * torch.tanh(h_raw / (2 * s)) if s > 0 else h_raw


def naive_barrier_and_gradients(xi, xj, ei, ej, config: BarrierConfig | None = None):
    """(h, ∂h/∂x_i, ∂h/∂x_j) with autograd."""
    xi = xi.detach().requires_grad_(True)
    xj = xj.detach().requires_grad_(True)
    h = naive_barrier(xi, xj, ei, ej, config)
    gi, gj = torch.autograd.grad(h.sum(), (xi, xj))
    return h.detach(), gi, gj
