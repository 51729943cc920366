"""The filtered ego's slack sums, yaw-rate clip and kept road boundaries against torch's sum,
numpy's clip and the boundary computed afresh."""

from __future__ import annotations

import numpy as np
import torch

from racbf.agents.filtered import _clip, _total, road_boundary
from racbf.control.road import boundary_segments, segment_joints
from racbf.data.scene import SceneMap

SPECIAL = (-0.0, 0.0, 5e-324, -5e-324, 1e-300, 3.5, -2.0, np.inf, -np.inf, np.nan)


def test_slack_sums_are_torchs_sums_bit_for_bit():
    rng = np.random.default_rng(2)
    for _ in range(20_000):
        n = int(rng.integers(0, 12))
        values = np.where(rng.random(n) < 0.5, -0.0, 0.0)
        for k in rng.choice(n, min(n, int(rng.integers(0, 4))), replace=False):
            values[k] = rng.choice(SPECIAL) if rng.random() < 0.3 else rng.exponential(10.0)
        values = values.reshape((1, n) if rng.random() < 0.5 else (n,))
        want = float(torch.from_numpy(values.copy()).sum())
        got = _total(values)
        assert np.float64(got).tobytes() == np.float64(want).tobytes() or (
            np.isnan(got) and np.isnan(want)
        )


def test_clip_is_numpys_clip_bit_for_bit():
    rng = np.random.default_rng(3)
    bounds = (-0.0, 0.0, -np.pi / 4, np.pi / 4, 5e-324, -1.0, 1.0, np.inf, -np.inf, np.nan)
    for _ in range(5_000):
        values = rng.choice(SPECIAL + (np.pi / 4, -np.pi / 4), int(rng.integers(0, 20)))
        values += rng.normal(0.0, 1.0, len(values)) * (rng.random(len(values)) < 0.3)
        lo, hi = float(rng.choice(bounds)), float(rng.choice(bounds))
        assert _clip(values, lo, hi).tobytes() == np.clip(values, lo, hi).tobytes()


def test_road_boundary_is_the_maps_boundary_kept_by_content():
    square = np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 8.0], [0.0, 8.0]])
    first = SceneMap(drivable_areas=[square, square + [49.5, 0.0]])
    same = SceneMap(drivable_areas=[square.copy(), square + [49.5, 0.0]])  # another window's
    other = SceneMap(drivable_areas=[square, square + [0.0, 7.5]])
    for scene_map in (first, other, None, SceneMap()):
        segments, joints = road_boundary(scene_map)
        want = boundary_segments(scene_map)
        assert segments.tobytes() == want.tobytes() and segments.shape == want.shape
        assert joints.tobytes() == segment_joints(want).tobytes()
    assert road_boundary(same)[0] is road_boundary(first)[0]
    assert road_boundary(other)[0] is not road_boundary(first)[0]
