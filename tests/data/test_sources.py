"""The checks every source shares (:mod:`racbf.data.sources`): the plausibility bounds."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.data.resample import MAX_TRACK_STEPS
from racbf.data.sources import (
    check_dt,
    check_plausible,
    check_scene_size,
    scene_from_tracks,
)
from racbf.errors import RacbfError


def tracks(x: float = 0.0, length: float = 4.5) -> tuple:
    """(positions [2, 3, 2], valid [2, 3], extents [2, 2]); agent "b" sits at (x, 0) at step 1."""
    positions = np.zeros((2, 3, 2))
    positions[1, 1, 0] = x
    extents = np.array([[4.5, 1.8], [length, 1.8]])
    return positions, np.ones((2, 3), dtype=bool), extents


def test_values_at_the_bounds_pass():
    positions, valid, extents = tracks(x=-1e7, length=100.0)
    check_plausible("f.csv", 1e-3, positions, valid, extents, ["a", "b"])
    check_plausible("f.csv", 10.0, positions, valid, extents, ["a", "b"])
    check_scene_size("f.csv", 200, MAX_TRACK_STEPS // 200)


@pytest.mark.parametrize(
    "x, length, dt, message",
    [
        (1.0000001e7, 4.5, 0.1, r"f.csv: agent b, step 1: position \(1e\+07, 0\) m: .*±1e\+07 m"),
        (np.nan, 4.5, 0.1, r"agent b, step 1: position \(nan, 0\) m"),
        (0.0, 1e308, 0.1, r"f.csv: agent b: extent \(length 1e\+308, width 1.8\) m .*\(0, 100\]"),
        (0.0, 0.0, 0.1, r"agent b: extent \(length 0, width 1.8\) m"),
        (0.0, 4.5, 1e-300, r"f.csv: dt 1e-300: the time step must lie in \[0.001, 10\] s"),
        (0.0, 4.5, np.inf, r"f.csv: dt inf: the time step must lie in"),
    ],
)
def test_implausible_values_are_one_line_naming_file_agent_and_field(x, length, dt, message):
    positions, valid, extents = tracks(x, length)
    with pytest.raises(RacbfError, match=message):
        check_plausible("f.csv", dt, positions, valid, extents, ["a", "b"])


def test_only_observed_samples_count():
    positions, valid, extents = tracks(x=1e308)
    valid[1, 1] = False  # a sample that is not observed may hold anything
    per_sample = np.repeat(extents[:, None], 3, axis=1)
    per_sample[1, 1] = (1e308, 1e308)
    check_plausible("f.csv", 0.1, positions, valid, per_sample, ["a", "b"])
    valid[1] = False  # an agent never observed: its extent is never used either
    extents[1] = (1e308, -1.0)
    check_plausible("f.csv", 0.1, positions, valid, extents, ["a", "b"])


def test_scene_from_tracks_checks_when_told_the_file():
    positions, valid, extents = tracks(x=1e308)
    args = ("s", 0.1, positions, np.zeros((2, 3)), valid, ["a", "b"], ["vehicle"] * 2, extents)
    with pytest.raises(RacbfError, match="f.csv: agent b, step 1: position"):
        scene_from_tracks(*args, source="f.csv")


def test_dt_and_scene_size_bounds():
    assert check_dt("f", "0.04", "timeStepSize") == 0.04
    with pytest.raises(RacbfError, match=r"f: timeStepSize 'fast': the time step must lie in"):
        check_dt("f", "fast", "timeStepSize")
    with pytest.raises(RacbfError, match=r"f: 400 tracks x 50001 steps"):
        check_scene_size("f", 400, MAX_TRACK_STEPS // 400 + 1)
