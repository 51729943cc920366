"""Interaction pairs (i, j, t) of a scene (paper Sec. V-B).

The paper keeps only interactions between vehicles whose headings differ by at most
θ_max = 100° (its data has no lane directions, so oncoming traffic is filtered out this way);
pairs are also limited to a radius around agent i, since far-apart vehicles do not interact.
"""

from __future__ import annotations

import numpy as np

from racbf.data.scene import Scene
from racbf.geometry import wrap_angle

_CHUNK_ELEMENTS = 4_000_000  # bound on the [pairs, steps] work arrays


def pairs(
    scene: Scene,
    theta_max_deg: float = 100.0,
    radius: float = 30.0,
    vehicles_only: bool = True,
) -> np.ndarray:
    """All interacting pairs of ``scene`` -> ``[P, 3]`` int64 rows (i, j, t), i < j.

    A row is kept when agents i and j are both valid at step t, both vehicles (unless
    ``vehicles_only`` is False), ``|wrap(θ_i − θ_j)| ≤ theta_max_deg`` and their centres are at
    most ``radius`` metres apart. Each unordered pair appears once per step; rows are sorted by
    t, then i, then j.
    """
    keep = np.asarray(scene.valid, dtype=bool)
    if vehicles_only:
        keep = keep & (np.asarray(scene.agent_types) == "vehicle")[:, None]
    agents = np.nonzero(keep.any(axis=1))[0]  # only agents that can be in a pair
    first, second = (agents[k] for k in np.triu_indices(len(agents), k=1))
    cos_max = np.cos(np.deg2rad(min(theta_max_deg, 180.0)))
    rows = []
    step = max(1, _CHUNK_ELEMENTS // max(1, scene.num_steps))
    for lo in range(0, first.shape[0], step):
        i, j = first[lo : lo + step], second[lo : lo + step]
        rows.append(_pairs_chunk(scene.states, keep, i, j, cos_max, radius))
    out = np.concatenate(rows) if rows else np.zeros((0, 3), dtype=np.int64)
    return out[np.lexsort((out[:, 1], out[:, 0], out[:, 2]))]


def _pairs_chunk(
    states: np.ndarray,
    keep: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    cos_max: float,
    radius: float,
) -> np.ndarray:
    """Rows (i, j, t) for candidate pairs ``i [Q]``, ``j [Q]`` over all steps."""
    both = keep[i] & keep[j]  # [Q, T]
    gap = states[i, :, :2] - states[j, :, :2]
    close = (gap**2).sum(-1) <= radius**2
    # |wrap(Δθ)| ≤ θ_max  ⇔  cos(Δθ) ≥ cos(θ_max) for θ_max in [0°, 180°]
    aligned = np.cos(wrap_angle(states[i, :, 3] - states[j, :, 3])) >= cos_max - 1e-12
    q, t = np.nonzero(both & close & aligned)
    return np.stack([i[q], j[q], t], axis=1).astype(np.int64)
