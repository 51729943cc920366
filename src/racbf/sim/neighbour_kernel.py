"""Compiled neighbour search of a closed-loop step (:func:`racbf.sim.rollout.rollout`).

The agents within the neighbour radius of the ego, nearest first, with the numbers of the
numpy expressions it replaces: the distance as ``np.linalg.norm`` of the offset (its squares
summed from +0.0, then the correctly rounded square root) and numpy's stable order on ties.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _within(states, x, y, radius):
    count = states.shape[0]
    distance = np.empty(count)
    near = 0
    for a in range(count):
        dx, dy = states[a, 0] - x, states[a, 1] - y
        distance[a] = math.sqrt(0.0 + ((0.0 + dx * dx) + dy * dy))
        near += distance[a] <= radius
    index = np.empty(near, np.int64)
    k = 0
    for a in range(count):
        if distance[a] <= radius:
            index[k] = a
            k += 1
    order = np.argsort(distance[index], kind="mergesort")
    return index[order]


def nearest_within(states: np.ndarray, ego: np.ndarray, radius: float) -> np.ndarray:
    """Indices ``[K]`` (int64) of the agents ``states [A, ≥2]`` (x, y m) within ``radius`` m of
    ``ego`` (x, y first), nearest first, ties in index order."""
    return _within(
        np.ascontiguousarray(states, dtype=np.float64), float(ego[0]), float(ego[1]), float(radius)
    )
