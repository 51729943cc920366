"""Stamps -> one uniform grid (:mod:`racbf.data.resample`): drifting stamps are accepted and
the samples interpolated onto the grid, checked against motion known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.data import load_scenes
from racbf.data.resample import MAX_STEPS, time_grid
from racbf.errors import RacbfError
from tests.data.test_scenarionet import scene_dict, write_pickle

INTERPOLATING_FIT = {"degree": 4, "window_s": 0.01, "fold_yaw_flips": False}


def drifting_stamps(seed: int = 0) -> np.ndarray:
    """198 stamps like a real Waymo scene that a single fitted grid refused: spacings of
    0.0986–0.1002 s (median ~0.09999 s), 30 of them short in one stretch, so the stamps drift
    unevenly (the mean spacing is ~0.09978 s; ~5 s in they are 0.03 s off the uniform grid
    through both ends)."""
    rng = np.random.default_rng(seed)
    spacing = np.clip(0.09999 + rng.normal(0.0, 0.0001, 197), 0.0986, 0.1002)
    spacing[20:50] = 0.0986
    return 3.7 + np.concatenate([[0.0], np.cumsum(spacing)])


def test_drifting_stamps_are_one_grid_and_a_constant_velocity_comes_out_exact():
    stamps = drifting_stamps()
    spacing = np.diff(stamps)
    assert 0.0985 < spacing.min() and spacing.max() < 0.10021
    grid = time_grid("f.pkl", stamps, "ts")
    assert grid.num_steps == 198 and grid.dt == pytest.approx((stamps[-1] - stamps[0]) / 197)
    # two tracks: one always valid, one valid for steps 5..150 only
    valid = np.ones((2, 198), dtype=bool)
    valid[1, :5] = valid[1, 151:] = False
    v, omega = np.array([[12.0, -3.0], [-7.0, 4.0]]), np.array([0.9, -1.3])
    t = stamps - stamps[0]
    x = np.array([[1.0e4, -2.0e3], [5.0, 6.0]])[:, None] + v[:, None] * t[None, :, None]
    yaw = np.angle(np.exp(1j * (np.array([3.0, -3.0])[:, None] + omega[:, None] * t)))
    values = np.concatenate([x, yaw[..., None]], axis=-1)
    out, ok = grid.resample(np.where(valid[..., None], values, 0.0), valid, angles=(2,))
    assert np.array_equal(ok, valid)  # every sample kept, none invented
    k = np.arange(198) * grid.dt  # the uniform grid times, s after the first stamp
    truth_x = np.array([[1.0e4, -2.0e3], [5.0, 6.0]])[:, None] + v[:, None] * k[None, :, None]
    truth_yaw = np.array([3.0, -3.0])[:, None] + omega[:, None] * k
    assert np.abs(out[..., :2] - truth_x)[valid].max() < 1e-8  # the ends extrapolate exactly
    assert np.abs(np.angle(np.exp(1j * (out[..., 2] - truth_yaw))))[valid].max() < 1e-9
    assert not out[~valid].any()


def test_a_missing_step_stays_invalid_and_irregular_stamps_are_refused():
    stamps = np.array([0.0, 0.1, 0.2, 0.4, 0.5])  # 0.3 s is missing
    grid = time_grid("f.csv", stamps, "timestamp_ms")
    assert grid.num_steps == 6 and grid.dt == 0.1
    out, ok = grid.resample(stamps[None, :, None] * 2.0, np.ones((1, 5), dtype=bool))
    assert ok.tolist() == [[True, True, True, False, True, True]]
    assert np.allclose(out[0, :, 0], [0.0, 0.2, 0.4, 0.0, 0.8, 1.0])
    with pytest.raises(RacbfError, match=r"f\.csv: timestamp_ms are not on a regular grid"):
        time_grid("f.csv", np.array([0.0, 0.1, 0.2, 0.35, 0.45]), "timestamp_ms")
    with pytest.raises(RacbfError, match="not increasing"):
        time_grid("f.csv", np.array([0.0, 0.1, 0.1]), "timestamp_ms")


def test_a_scenarionet_file_with_drifting_stamps_reads_on_the_grid(tmp_path):
    stamps = drifting_stamps(1)
    file = write_pickle(tmp_path / "drift.pkl", scene_dict(ts=stamps))
    (scene,) = load_scenes("scenarionet", str(file), fit=INTERPOLATING_FIT, window_s=0)
    assert scene.num_steps == 198 and scene.dt == pytest.approx(np.ptp(stamps) / 197, abs=1e-6)
    k = scene.agent_ids.index("ego")  # 8 m/s at 0.1 rad from (-20, 0) at time 0
    t = stamps[0] + np.arange(198) * scene.dt
    truth = np.array([-20.0, 0.0]) + 8.0 * t[:, None] * np.array([np.cos(0.1), np.sin(0.1)])
    assert scene.valid[k].all() and np.abs(scene.states[k, :, :2] - truth).max() < 1e-6
    assert np.allclose(scene.states[k, :, 2], 8.0, atol=1e-6)


def test_too_many_steps_is_one_line_before_allocating(tmp_path):
    """A last stamp of 1e5 s at 0.1 s steps (a million steps) is refused from the stamps alone."""
    stamps = np.append(np.arange(59) * 0.1, 1e5)
    file = write_pickle(tmp_path / "long.pkl", scene_dict(ts=stamps))
    with pytest.raises(RacbfError, match=f"at most {MAX_STEPS} steps") as err:
        load_scenes("scenarionet", str(file))
    assert str(file) in str(err.value) and "\n" not in str(err.value)


def test_too_many_track_steps_is_one_line_before_allocating():
    grid = time_grid("big.csv", np.arange(1000) * 0.1, "timestamp_ms")
    rows = np.arange(3)
    with pytest.raises(RacbfError, match=r"big\.csv: 30000 tracks x 1000 steps; a scene has"):
        grid.scatter(rows, rows, np.zeros((3, 2)), num_tracks=30_000)
    with pytest.raises(RacbfError, match=r"big\.csv: 60000 tracks; a scene has at most 50000"):
        grid.scatter(rows, rows, np.zeros((3, 2)), num_tracks=60_000)
