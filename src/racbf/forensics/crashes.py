"""Collisions in a scene (a recorded log or a rollout): exact oriented-box overlap (Sec. V-D).

Two agents collide at step t when their boxes overlap, i.e. the exact signed distance of
:func:`racbf.geometry.box_signed_distance` is negative (deeper than ``min_depth``). A crash is
reported once per pair, at its first contact step. Candidate pairs are pre-filtered by their
bounding circles (centre distance ≤ sum of half-diagonals), which never drops an overlap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from racbf.data.scene import Scene
from racbf.geometry import box_signed_distance

_CHUNK_ELEMENTS = 2_000_000  # bound on the [pairs, steps] work arrays


@dataclass(frozen=True)
class Crash:
    """First contact of one pair of agents.

    Attributes:
        scene_id: the scene.
        agent_a, agent_b: agent indices into the scene, ``agent_a < agent_b``.
        step: first step at which the boxes overlap.
        time: ``scene.timestamps[step]``, s.
        depth: penetration depth at first contact (−signed distance), m.
        max_depth: deepest penetration over the pair's contact steps, m.
        contact_steps: number of steps with overlap.
        preexisting: the boxes already overlapped when both agents were first observed together
            (a track artefact or a spawn overlap: there is no history before it to judge).
    """

    scene_id: str
    agent_a: int
    agent_b: int
    step: int
    time: float
    depth: float
    max_depth: float
    contact_steps: int
    preexisting: bool = False


def pair_signed_distances(scene: Scene, a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Exact box signed distances of agents ``a [P]`` and ``b [P]`` at steps ``t [P]`` -> ``[P]``."""
    a, b, t = (np.asarray(x, dtype=np.int64) for x in (a, b, t))

    def tensor(values: np.ndarray) -> torch.Tensor:  # fancy-indexed: a writable copy
        return torch.from_numpy(np.asarray(values, dtype=np.float64))

    x_a, x_b = tensor(scene.states[a, t]), tensor(scene.states[b, t])
    e_a, e_b = tensor(scene.extents[a]), tensor(scene.extents[b])
    sd = box_signed_distance(x_a[:, :2], x_a[:, 3], e_a, x_b[:, :2], x_b[:, 3], e_b)
    return sd.numpy()


def find_crashes(scene: Scene, vehicles_only: bool = True, min_depth: float = 0.0) -> list[Crash]:
    """Every colliding pair of ``scene`` with its first contact, ordered by time then agents.

    Args:
        scene: a log or a rollout.
        vehicles_only: only pairs of two ``"vehicle"`` agents (the paper's setting).
        min_depth: overlaps no deeper than this (m) are ignored (box annotation noise).
    """
    keep = np.asarray(scene.valid, dtype=bool)
    if vehicles_only:
        keep = keep & (np.asarray(scene.agent_types) == "vehicle")[:, None]
    first, second = np.triu_indices(scene.num_agents, k=1)
    reach = 0.5 * np.linalg.norm(scene.extents, axis=-1)  # half-diagonals [A]
    parts: list[np.ndarray] = []
    chunk = max(1, _CHUNK_ELEMENTS // max(1, scene.num_steps))
    for lo in range(0, first.shape[0], chunk):
        a, b = first[lo : lo + chunk], second[lo : lo + chunk]
        gap = np.linalg.norm(scene.states[a, :, :2] - scene.states[b, :, :2], axis=-1)
        near = keep[a] & keep[b] & (gap <= (reach[a] + reach[b])[:, None] + 1e-9)
        q, t = np.nonzero(near)
        parts.append(np.stack([a[q], b[q], t], 1))
    rows = np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.int64)
    if rows.shape[0] == 0:
        return []
    sd = pair_signed_distances(scene, rows[:, 0], rows[:, 1], rows[:, 2])
    hit = sd < -min_depth
    return _first_contacts(scene, rows[hit, 0], rows[hit, 1], rows[hit, 2], -sd[hit])


def _first_contacts(
    scene: Scene, a: np.ndarray, b: np.ndarray, t: np.ndarray, depth: np.ndarray
) -> list[Crash]:
    """One :class:`Crash` per distinct (a, b) among contact rows ``[K]``."""
    crashes = []
    for pa, pb in sorted(set(zip(a.tolist(), b.tolist(), strict=True))):
        mine = (a == pa) & (b == pb)
        steps, depths = t[mine], depth[mine]
        k = int(np.argmin(steps))
        seen_before = bool((scene.valid[pa, : steps[k]] & scene.valid[pb, : steps[k]]).any())
        crashes.append(
            Crash(
                scene_id=scene.scene_id,
                agent_a=pa,
                agent_b=pb,
                step=int(steps[k]),
                time=float(scene.timestamps[steps[k]]),
                depth=float(depths[k]),
                max_depth=float(depths.max()),
                contact_steps=int(steps.size),
                preexisting=not seen_before,
            )
        )
    return sorted(crashes, key=lambda c: (c.time, c.agent_a, c.agent_b))
