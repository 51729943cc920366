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

import numba
import numpy as np

from racbf.barrier_kernel import kernel_array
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
    rows = np.array([_row(reversed_ids, agent) for agent in ids], dtype=np.int64)
    if window % 2 == 1 and step < scene.states.shape[1] and scene.states.dtype == np.float64:
        if median_turns(scene.states, scene.valid, rows, start, step, rates):
            return rates / scene.dt
        rates[:] = 0.0  # a NaN heading: numpy's median below
    seen = np.flatnonzero(rows >= 0)
    seen = seen[scene.valid[rows[seen], start : step + 1].all(axis=1)]
    if len(seen):
        turns = np.diff(scene.states[rows[seen], start : step + 1, 3], axis=1)
        rates[seen] = np.median((turns + 0.5 * math.pi) % math.pi - 0.5 * math.pi, axis=1)
    return rates / scene.dt


@numba.njit(cache=True)
def median_turns(
    states: np.ndarray, valid: np.ndarray, rows: np.ndarray, start: int, stop: int, out: np.ndarray
) -> bool:
    """The rule of :func:`yaw_rates` for an odd window, before the division by dt: ``out[n]``
    the median of agent ``rows[n]``'s heading changes over steps ``start..stop`` (modulo π),
    left as is where ``rows[n] < 0`` or the agent was not observed at all of them.

    The median is the middle of the sorted turns, as numpy's median of an odd count (no turn
    is −0.0, so equal turns have equal bits and the sort's order among them does not
    matter). Returns False, at the first NaN turn, where numpy's median gives NaN.
    """
    width = stop - start
    turns = np.empty(width)
    for n in range(len(rows)):
        row = rows[n]
        if row < 0 or not valid[row, start : stop + 1].all():
            continue
        for t in range(width):
            turn = states[row, start + t + 1, 3] - states[row, start + t, 3]
            value = (turn + 0.5 * math.pi) % math.pi - 0.5 * math.pi
            if np.isnan(value):
                return False
            k = t  # insertion sort
            while k > 0 and turns[k - 1] > value:
                turns[k] = turns[k - 1]
                k -= 1
            turns[k] = value
        out[n] = turns[width // 2]
    return True


def _row(reversed_ids: list[str], agent: str) -> int:
    """The agent's row in the scene (its last, as a dict of the ids keeps it), −1 when absent."""
    try:
        return len(reversed_ids) - 1 - reversed_ids.index(agent)
    except ValueError:
        return -1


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


def with_chord_neighbours(
    states: np.ndarray, extents: np.ndarray, rates: np.ndarray, horizon: float, min_rate: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The neighbours followed by their chord neighbours (:func:`chord_neighbours`, the same
    numbers): states ``[N + M, 4]``, extents ``[N + M, 2]`` (each chord neighbour its car's)
    and ``source [M]``; ``states`` and ``extents [N, 2]`` themselves where no one turns. One
    compiled pass for float64 arrays."""
    arrays = (states, extents, rates)
    if not all(isinstance(a, np.ndarray) and a.dtype == np.float64 for a in arrays):
        chords, source = chord_neighbours(states, rates, horizon, min_rate)
        if source.size == 0:
            return states, extents, source
        return np.concatenate((states, chords)), np.concatenate((extents, extents[source])), source
    both, sizes, source = _with_chords(
        kernel_array(states, np.float64),
        kernel_array(extents, np.float64),
        kernel_array(rates, np.float64),
        float(horizon),
        float(min_rate),
    )
    if source.size == 0:
        return states, extents, source
    return both, sizes, source


# no fast-math: the chord's heading θ + (0.5 ω)·T rounded as chord_neighbours' numpy rounds it
@numba.njit(cache=True)
def _with_chords(states, extents, rates, horizon, min_rate):
    count = states.shape[0]
    turning = 0
    for k in range(count):
        turning += abs(rates[k]) > min_rate
    both = np.empty((count + turning, 4))
    sizes = np.empty((count + turning, 2))
    source = np.empty(turning, np.int64)
    both[:count] = states
    sizes[:count] = extents
    q = count
    for k in range(count):
        if abs(rates[k]) > min_rate:
            source[q - count] = k
            for c in range(3):
                both[q, c] = states[k, c]
            both[q, 3] = states[k, 3] + 0.5 * rates[k] * horizon
            sizes[q, 0], sizes[q, 1] = extents[k, 0], extents[k, 1]
            q += 1
    return both, sizes, source
