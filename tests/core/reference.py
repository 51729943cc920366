"""Independent brute-force references for the core math (shapely polygons, explicit loops)."""

from __future__ import annotations

import math

import numpy as np
import shapely.geometry as sg


def corners(center, heading, extent) -> np.ndarray:
    """Corners of an oriented box, computed directly with numpy: ``[4, 2]``."""
    c, s = math.cos(heading), math.sin(heading)
    half_l, half_w = extent[0] / 2, extent[1] / 2
    local = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w]])
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(center) + local @ rot.T


def signed_distance(box_a: np.ndarray, box_b: np.ndarray) -> float:
    """Signed distance of two convex polygons: shapely distance apart, minus the separating
    axis theorem's minimal translation (over all face normals of both) when overlapping."""
    pa, pb = sg.Polygon(box_a), sg.Polygon(box_b)
    if not pa.intersects(pb):
        return pa.distance(pb)
    depth = math.inf
    for poly in (box_a, box_b):
        for k in range(len(poly)):
            edge = poly[(k + 1) % len(poly)] - poly[k]
            normal = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)
            for n in (normal, -normal):
                depth = min(depth, (box_a @ n).max() - (box_b @ n).min())
    return -depth


def barrier(
    state_i,
    state_j,
    extent_i,
    extent_j,
    horizon=1.0,
    dt=0.01,
    d_min=0.4,
    kappa=20.0,
    saturation=5.0,
) -> float:
    """h by explicit rollout of the idle flow, one sample at a time."""
    steps = round(horizon / dt)
    xi, xj = np.array(state_i, dtype=float), np.array(state_j, dtype=float)
    d = []
    for _ in range(steps + 1):
        d.append(
            signed_distance(corners(xi[:2], xi[3], extent_i), corners(xj[:2], xj[3], extent_j))
            - d_min
        )
        for x in (xi, xj):  # Euler is exact for the idle flow (v, θ constant)
            x[:2] += dt * x[2] * np.array([math.cos(x[3]), math.sin(x[3])])
    d = np.array(d)
    m = d.min()
    h_raw = m - math.log(np.exp(-kappa * (d - m)).sum()) / kappa
    return saturation * math.tanh(h_raw / (2 * saturation)) if saturation > 0 else h_raw
