import numpy as np
import pytest
import torch

from racbf.geometry import box_corners, box_signed_distance
from tests.core.reference import corners, signed_distance


def _random_boxes(rng, n):
    return (
        rng.normal(size=(n, 2)) * 3,
        rng.uniform(-7, 7, n),
        rng.uniform(0.3, 5, (n, 2)),
        rng.normal(size=(n, 2)) * 3,
        rng.uniform(-7, 7, n),
        rng.uniform(0.3, 5, (n, 2)),
    )


def test_corners_match_numpy():
    rng = np.random.default_rng(0)
    ci, ti, ei, *_ = _random_boxes(rng, 20)
    got = box_corners(torch.tensor(ci), torch.tensor(ti), torch.tensor(ei)).numpy()
    for k in range(20):
        np.testing.assert_allclose(got[k], corners(ci[k], ti[k], ei[k]), atol=1e-12)


def test_signed_distance_matches_shapely_and_sat():
    rng = np.random.default_rng(1)
    boxes = _random_boxes(rng, 600)
    sd = box_signed_distance(*(torch.tensor(b) for b in boxes)).numpy()
    ci, ti, ei, cj, tj, ej = boxes
    ref = np.array(
        [
            signed_distance(corners(ci[k], ti[k], ei[k]), corners(cj[k], tj[k], ej[k]))
            for k in range(600)
        ]
    )
    assert (ref < 0).sum() > 50 and (ref > 0).sum() > 50  # both regimes exercised
    np.testing.assert_allclose(sd, ref, atol=1e-9)


@pytest.mark.parametrize("offset", [0.0, 1e-9, np.pi / 2, np.pi])
def test_aligned_and_nearly_aligned_boxes(offset):
    # axis-aligned boxes give collinear octagon edges; the distance must stay exact
    ci, cj = np.array([0.0, 0.0]), np.array([5.0, 1.9])
    ei, ej = np.array([4.0, 2.0]), np.array([4.0, 2.0])
    t = torch.tensor
    sd = box_signed_distance(
        t(ci), t(0.0, dtype=torch.float64), t(ei), t(cj), t(offset, dtype=torch.float64), t(ej)
    ).item()
    ref = signed_distance(corners(ci, 0.0, ei), corners(cj, offset, ej))
    assert sd == pytest.approx(ref, abs=1e-8)


def test_identical_boxes_have_full_penetration():
    # two 4x2 boxes on top of each other: smallest separating move is the width, 2 m
    z = torch.zeros(2, dtype=torch.float64)
    e = torch.tensor([4.0, 2.0], dtype=torch.float64)
    sd = box_signed_distance(
        z, torch.tensor(0.3, dtype=torch.float64), e, z, torch.tensor(0.3, dtype=torch.float64), e
    )
    assert sd.item() == pytest.approx(-2.0, abs=1e-12)
