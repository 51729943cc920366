"""Chord neighbours: a straight backup flow along a turning neighbour's arc.

The barrier's idle backup flow (the paper's k_B = 0) carries a neighbour along its tangent. A car
turning at ω leaves that line by ½vωτ²: 5.5 m within T = 1 s for a car circulating in a
roundabout at 17 m/s and 0.65 rad/s, so the ego's rows see it late, and an ego entering the
roundabout can even be asked to speed up across the tangent line (ahead of where the car will
not be). Held at its yaw rate the car drives an arc of angle ωT over [0, T]; the straight line
along the arc's chord, heading θ + ωT/2 from the car's position, strays from the arc by at most
its sagitta, about vωT²/8 (1.4 m in the example). A *chord neighbour* is the same car with that
heading; the filter gives it one more row, beside the paper's (the ego must meet both), so the
prediction of a turning car is the union of its tangent and its chord. ω is read from the car's
last observed headings (:func:`yaw_rates`).
"""

from __future__ import annotations

import math

import numpy as np

from racbf.data.scene import Scene


def yaw_rates(scene: Scene, step: int, ids: tuple[str, ...], window: int = 3) -> np.ndarray:
    """Each neighbour's yaw rate ``[N]``, rad/s: the median of its last ``window`` one-step
    heading changes, each taken modulo π (0 where it was not observed at all of those steps).

    A track's heading that turns around (by π: a car reversing along its path, a flipped
    estimate) is not a turn: no car turns by π/2 within one step. The median ignores a single
    remaining jump.
    """
    rates = np.zeros(len(ids))
    start = step - window
    if start < 0 or len(ids) == 0:
        return rates
    reversed_ids = scene.agent_ids[::-1]
    rows = np.array([_row(reversed_ids, agent) for agent in ids])
    seen = np.flatnonzero(rows >= 0)
    seen = seen[scene.valid[rows[seen], start : step + 1].all(axis=1)]
    if len(seen):
        headings = scene.states[rows[seen], start : step + 1, 3]
        turns = headings[:, 1:] - headings[:, :-1]
        rates[seen] = _median((turns + 0.5 * math.pi) % math.pi - 0.5 * math.pi)
    return rates / scene.dt


def _row(reversed_ids: list[str], agent: str) -> int:
    """The agent's row in the scene (its last, as a dict of the ids keeps it), −1 when absent."""
    try:
        return len(reversed_ids) - 1 - reversed_ids.index(agent)
    except ValueError:
        return -1


def _median(values: np.ndarray) -> np.ndarray:
    """``np.median(values, axis=1)`` of ``[M, K]`` (the same numbers): for odd K without NaN,
    the middle of the sorted row (numpy's median of one middle element is that element)."""
    width = values.shape[1]
    if width % 2 == 0 or np.isnan(values).any():
        return np.median(values, axis=1)
    return np.sort(values, axis=1)[:, width // 2]


def chord_neighbours(
    states: np.ndarray, rates: np.ndarray, horizon: float, min_rate: float
) -> tuple[np.ndarray, np.ndarray]:
    """The chord neighbours of those turning faster than ``min_rate`` (module docstring).

    Args: states ``[N, 4]`` (x, y, v, θ); rates ``[N]`` yaw rates, rad/s; horizon: T, s.
    Returns: their states ``[M, 4]`` (heading θ + ωT/2) and ``source [M]``, each one's row in
    ``states``.
    """
    source = np.flatnonzero(np.abs(rates) > min_rate)
    chords = states[source].copy()
    chords[:, 3] += 0.5 * rates[source] * horizon
    return chords, source
