"""Hostile input to racbf.SafetyFilter and racbf.Road: each is one ValueError naming the
argument and what is wrong, raised before anything is allocated from its sizes."""

from __future__ import annotations

import math

import numpy as np
import pytest

import racbf

CAR = np.array([4.5, 1.9])
EGO = np.array([0.0, 0.0, 15.0, 0.0])
OTHERS = np.array([[22.0, 0.3, 6.0, 0.02], [8.0, 3.6, 14.0, 1e-3], [60.0, -3.5, 12.0, math.pi]])
SIZES = np.tile(CAR, (3, 1))
ROAD = [np.array([[-50.0, -5.5], [200.0, -5.5], [200.0, 5.5], [-50.0, 5.5]])]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"ego_state": np.zeros(3)}, r"ego_state must have shape \[4\]"),
        ({"ego_extent": [4.5, 1.9, 1.0]}, "ego_extent must have shape"),
        ({"others_state": np.zeros((2, 3))}, "others_state must have shape"),
        ({"others_extent": np.ones((2, 2))}, r"others_extent must have shape \[3, 2\]"),
        ({"u_des": [1.0, math.nan]}, "u_des holds a non-finite value"),
        ({"ego_state": [0.0, math.inf, 1.0, 0.0]}, "ego_state holds a non-finite"),
        ({"others_yaw_rate": [0.1, 0.2]}, "others_yaw_rate must have shape"),
        ({"ego_extent": [4.5, -1.0]}, "ego_extent .* must be > 0"),
        ({"road": "a road"}, "road must be a racbf.Road"),
    ],
)
def test_bad_input_is_one_clear_value_error(change, message):
    args = {
        "ego_state": EGO,
        "ego_extent": CAR,
        "others_state": OTHERS,
        "others_extent": SIZES,
        "u_des": [0.0, 0.0],
    }
    keywords = {k: change.pop(k) for k in ("others_yaw_rate", "road") if k in change}
    args.update(change)
    with pytest.raises(ValueError, match=message) as caught:
        racbf.SafetyFilter().step(**args, **keywords)
    assert "\n" not in str(caught.value)


def test_road_polygons_are_checked():
    with pytest.raises(ValueError, match=r"polygon 1 must have shape \[K >= 3, 2\]"):
        racbf.Road.from_polygons([ROAD[0], np.zeros((2, 2))])
    with pytest.raises(ValueError, match="polygon 0 holds a non-finite"):
        racbf.Road.from_polygons([np.array([[0, 0], [1, 0], [math.nan, 1.0]])])


def test_sizes_beyond_the_bounds_are_refused():
    f = racbf.SafetyFilter()
    many = np.zeros((1, 10_001, 4))
    with pytest.raises(ValueError, match=r"N <= 10000"):
        f.step_many(EGO[None], CAR[None], many, np.ones((1, 10_001, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"mask must be a bool array of shape \[1, 3\]"):
        f.step_many(
            EGO[None], CAR[None], OTHERS[None], SIZES[None], np.zeros((1, 2)), mask=[[1, 1, 1]]
        )
    with pytest.raises(ValueError, match="more than 100000 polygons"):
        racbf.Road.from_polygons([ROAD[0]] * 100_001)
