"""The scene recorder's snapshots against inputs differenced from scratch."""

from __future__ import annotations

import math

import numpy as np

from racbf.data.recording import AgentStates, SceneRecorder, finite_difference_inputs


def _by_hand(states: np.ndarray, valid: np.ndarray, dt: float) -> np.ndarray:
    """Forward differences of v and θ (wrapped), the last one held at a track's end."""
    a, t = valid.shape
    out = np.zeros((a, t, 2))
    for i in range(a):
        for c in range(t - 1):
            if valid[i, c] and valid[i, c + 1]:
                turn = states[i, c + 1, 3] - states[i, c, 3]
                turn = math.remainder(turn, 2.0 * math.pi)
                out[i, c] = ((states[i, c + 1, 2] - states[i, c, 2]) / dt, turn / dt)
        for c in range(1, t):
            ends = c == t - 1 or not valid[i, c + 1]
            if valid[i, c] and valid[i, c - 1] and ends:
                out[i, c] = out[i, c - 1]
    return out


def test_snapshots_after_every_step_match_differences_from_scratch():
    rng = np.random.default_rng(2)
    steps, dt = 40, 0.1
    names = [f"a{k}" for k in range(13)]  # more than the recorder's first 8 rows
    present = rng.random((len(names), steps)) < 0.7
    tracks = rng.normal(0.0, 3.0, (len(names), steps, 4))
    recorder = SceneRecorder("s", dt, steps, None)
    for k in range(steps):
        here = [i for i in rng.permutation(len(names)) if present[i, k]]
        recorder.record(
            k,
            AgentStates(
                tuple(names[i] for i in here),
                ("vehicle",) * len(here),
                np.ones((len(here), 2)),
                tracks[here, k],
            ),
        )
        scene = recorder.scene(k, {names[0]: np.full((k, 2), 7.0)} if k % 3 else None)
        rows = [names.index(a) for a in scene.agent_ids]
        np.testing.assert_array_equal(scene.valid, present[rows, : k + 1])
        np.testing.assert_array_equal(scene.states[scene.valid], tracks[rows, : k + 1][scene.valid])
        expected = finite_difference_inputs(scene.states, scene.valid, dt)
        np.testing.assert_allclose(expected, _by_hand(scene.states, scene.valid, dt), atol=1e-9)
        if k % 3 and names[0] in scene.agent_ids:
            expected[scene.agent_ids.index(names[0]), :k] = 7.0
        assert scene.inputs.tobytes() == expected.tobytes()
    # an earlier snapshot after later steps, and a step recorded again
    early = recorder.scene(10)
    assert (
        early.inputs.tobytes() == finite_difference_inputs(early.states, early.valid, dt).tobytes()
    )
    moved = AgentStates((names[1], "late"), ("vehicle",) * 2, np.ones((2, 2)), np.ones((2, 4)))
    recorder.record(20, moved)
    full = recorder.scene(steps - 1)
    assert full.inputs.tobytes() == finite_difference_inputs(full.states, full.valid, dt).tobytes()
    assert full.states[full.agent_ids.index(names[1]), 20].tolist() == [1.0] * 4


def _as_arrays(states: np.ndarray, valid: np.ndarray, dt: float) -> np.ndarray:
    """The same differences as whole-array numpy expressions (wrap (Δθ + π) mod 2π − π)."""
    out = np.zeros(states.shape[:2] + (2,))
    if states.shape[1] < 2:
        return out
    both = valid[:, :-1] & valid[:, 1:]
    turn = (states[:, 1:, 3] - states[:, :-1, 3] + np.pi) % (2.0 * np.pi) - np.pi
    out[:, :-1, 0] = np.where(both, (states[:, 1:, 2] - states[:, :-1, 2]) / dt, 0.0)
    out[:, :-1, 1] = np.where(both, turn / dt, 0.0)
    hold = both.copy()
    hold[:, :-1] &= ~both[:, 1:]
    out[:, 1:] = np.where(hold[..., None], out[:, :-1], out[:, 1:])
    return out


def test_compiled_differences_are_the_array_expressions_bit_for_bit():
    rng = np.random.default_rng(8)
    for trial in range(400):
        agents, steps = int(rng.integers(1, 20)), int(rng.integers(1, 30))
        states = rng.normal(0.0, 4.0, (agents, steps, 4))
        states[..., 3] = rng.uniform(-3 * math.pi, 3 * math.pi, (agents, steps))
        valid = rng.random((agents, steps)) < rng.uniform(0.3, 1.0)
        dt = (0.1, 0.04, 0.5)[trial % 3]
        got = finite_difference_inputs(states, valid, dt)
        assert got.tobytes() == _as_arrays(states, valid, dt).tobytes()
