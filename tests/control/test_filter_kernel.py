"""racbf.control.filter_kernel against the numpy expressions it replaces, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.control.filter_kernel import masked, pairwise_sum, total_violation


def values(rng, shape):
    """Normal values over many magnitudes, with exact zeros (both signs) and ties."""
    x = rng.standard_normal(shape) * np.exp(rng.uniform(-30, 30, shape))
    x[rng.random(shape) < 0.1] = 0.0
    x[rng.random(shape) < 0.05] = -0.0
    return x


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 15, 16, 17, 127, 128, 129, 257, 1000])
def test_pairwise_sum_is_numpys_sum(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        x = values(rng, n + 3)
        got = 0.0 + pairwise_sum(x, 3, n)
        assert np.float64(got).tobytes() == x[3:].sum().tobytes()


@pytest.mark.parametrize("rows", [0, 1, 5, 8, 19, 40, 130])
def test_total_violation_is_the_numpy_expression(rows):
    rng = np.random.default_rng(rows + 100)
    lg, offset = values(rng, (6, rows, 2)), values(rng, (6, rows))
    mask = rng.random((6, rows)) < 0.7
    u = values(rng, (6, 2))
    value = (lg * u[:, None, :]).sum(-1) + offset
    want = np.where(mask, np.maximum(-value, 0.0), 0.0).sum(-1)
    assert total_violation(lg, offset, mask, u).tobytes() == want.tobytes()


def test_masked_zeroes_the_padding_rows():
    rng = np.random.default_rng(5)
    lg, offset = values(rng, (4, 9, 2)), values(rng, (4, 9))
    lg[0, 3] = np.nan
    offset[2, 1] = np.inf
    mask = rng.random((4, 9)) < 0.5
    mask[0, 3] = mask[2, 1] = False
    assert masked(lg, mask).tobytes() == np.where(mask[..., None], lg, 0.0).tobytes()
    assert masked(offset, mask).tobytes() == np.where(mask, offset, 0.0).tobytes()
    assert masked(np.zeros((0, 3, 2)), np.zeros((0, 3), bool)).shape == (0, 3, 2)
