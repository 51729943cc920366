"""racbf.finite against numpy's own isfinite and > 0, on every layout a caller passes."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.finite import all_finite, any_fault


def arrays(seed: int):
    """Float arrays of 0–3 dimensions, C-ordered, transposed and strided, float64 and float32,
    with a NaN, ±inf, 0 or a negative number at a random place in some of them."""
    rng = np.random.default_rng(seed)
    for shape in [(), (0,), (1,), (7,), (3, 4), (2, 3, 2), (5, 0)]:
        for dtype in (np.float64, np.float32):
            base = rng.uniform(0.5, 2.0, size=shape).astype(dtype)
            for bad in (None, np.nan, np.inf, -np.inf, 0.0, -3.0):
                a = base.copy()
                if bad is not None and a.size:
                    a.flat[rng.integers(a.size)] = bad
                yield a
                if a.ndim >= 2:
                    yield a.T  # not C-contiguous
                if a.ndim >= 1 and a.shape[0] > 2:
                    yield a[::2]  # strided


@pytest.mark.parametrize("seed", range(3))
def test_agrees_with_numpy(seed):
    for a in arrays(seed):
        finite = bool(np.isfinite(a).all())
        positive = bool((a > 0).all())
        assert all_finite(a) == finite
        assert any_fault((a,)) == (not finite)
        assert any_fault((), (a,)) == (not positive)
        assert any_fault((a,), (a,)) == (not (finite and positive))


def test_every_array_is_checked():
    good, bad = np.ones(3), np.array([1.0, np.nan])
    for k in range(4):
        finite = [good] * 4
        finite[k] = bad
        assert any_fault(tuple(finite))
        assert not all_finite(*finite)
    assert not any_fault((good, good), (good, good))
    assert any_fault((good,), (good, -good))
    assert all_finite()  # nothing to check
