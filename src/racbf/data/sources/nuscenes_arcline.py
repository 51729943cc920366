"""Lane centrelines of the nuScenes map expansion: the ``arcline_path_3`` geometry.

A lane is a list of arcline paths. Each path starts at ``start_pose`` (x, y in m, yaw in rad)
and runs through three segments of lengths ``segment_length`` (m), each of constant curvature
``+1/radius`` (``L``, a left arc), ``-1/radius`` (``R``, a right arc) or 0 (``S``, a line), as
the letters of its ``shape`` (``"LSR"``, ``"RLR"``, ...) say: a Reeds-Shepp-like word. A path of
length ``l`` is sampled at ``ceil(l / resolution) + 1`` poses evenly spaced in arc length (2 for
a path of length 0), both ends included, so the end of one path and the start of the next are
both kept, as the devkit's ``discretize_lane`` does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

SHAPE_LETTERS = {"L": 1.0, "R": -1.0, "S": 0.0}
MAX_LANE_LENGTH_M = 10_000.0  # one lane's arcline paths together at most this long


def check_arcline(path: object) -> str | None:
    """What is wrong with one arcline path record (None: nothing)."""
    if not isinstance(path, dict):
        return "not an object"

    def numbers(value: object, size: int) -> bool:
        return (
            isinstance(value, list)
            and len(value) == size
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
            and all(math.isfinite(v) for v in value)
        )

    shape, radius = path.get("shape"), path.get("radius")
    if not numbers(path.get("start_pose"), 3):
        return "'start_pose' is not 3 finite numbers"
    if not (isinstance(shape, str) and len(shape) == 3 and set(shape) <= set(SHAPE_LETTERS)):
        return f"'shape' {shape!r} is not three of the letters L, R, S"
    if not (numbers([radius], 1) and radius > 0):  # type: ignore[operator]
        return f"'radius' {radius!r} is not a positive number"
    if not (numbers(path.get("segment_length"), 3) and min(path["segment_length"]) >= 0):
        return "'segment_length' is not 3 finite lengths >= 0"
    return None


def lane_length(lane: Sequence[dict]) -> float:
    """Arc length of a lane (its checked paths together), m."""
    return float(sum(sum(p["segment_length"]) for p in lane))


def arcline_poses(path: dict, s: np.ndarray) -> np.ndarray:
    """Poses ``[N, 3]`` (x, y m; yaw rad in [-π, π)) at arc lengths ``s [N]`` (m, clipped to the
    path) along one checked arcline path, in closed form."""
    lengths = np.asarray(path["segment_length"], dtype=np.float64)
    kappa = np.array([SHAPE_LETTERS[c] for c in path["shape"]]) / float(path["radius"])
    starts = [np.asarray(path["start_pose"], dtype=np.float64)]
    for k, length in zip(kappa[:2], lengths[:2], strict=True):
        starts.append(_advance(starts[-1][None], k, np.array([length]))[0])
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, lengths.sum())
    segment = np.minimum(np.searchsorted(np.cumsum(lengths)[:2], s, side="left"), 2)
    offset = s - np.concatenate([[0.0], np.cumsum(lengths)[:2]])[segment]
    out = np.empty((len(s), 3))
    for i in range(3):
        pick = segment == i
        out[pick] = _advance(np.broadcast_to(starts[i], (pick.sum(), 3)), kappa[i], offset[pick])
    out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return out


def _advance(pose: np.ndarray, kappa: float, ds: np.ndarray) -> np.ndarray:
    """Poses ``[N, 3]`` after ``ds [N]`` m at constant curvature ``kappa`` (1/m) from ``pose``."""
    x, y, yaw = pose[:, 0], pose[:, 1], pose[:, 2]
    if abs(kappa) < 1e-12:
        return np.stack([x + ds * np.cos(yaw), y + ds * np.sin(yaw), yaw], -1)
    end = yaw + kappa * ds
    return np.stack(
        [x + (np.sin(end) - np.sin(yaw)) / kappa, y - (np.cos(end) - np.cos(yaw)) / kappa, end], -1
    )


def discretize_lane(lane: Sequence[dict], resolution: float) -> np.ndarray:
    """Poses ``[P, 3]`` along a lane of checked arcline paths, ``resolution`` m apart at most
    (see the module docstring); ``[0, 3]`` for no paths."""
    parts = [np.empty((0, 3))]
    for path in lane:
        length = float(sum(path["segment_length"]))
        n = max(math.ceil(length / resolution), 1) + 1
        parts.append(arcline_poses(path, np.linspace(0.0, length, n)))
    return np.concatenate(parts)
