"""The row groups read their pairs in place (:func:`racbf.barrier_kernel.barrier_terms_indexed`);
checked against the kernel run on gathered copies whose headings were turned in numpy, against
the torch path, and against groups assembled from such gathered evaluations."""

import math

import numpy as np
import pytest

from racbf.barrier import BarrierConfig
from racbf.barrier_kernel import barrier_terms_indexed, barrier_terms_packed
from racbf.control import FilterConfig
from racbf.control.rows import ONE_SIDED, packed_terms, row_groups

BARRIER = BarrierConfig()
PARAMS = (
    BARRIER.num_samples - 1,
    BARRIER.dt,
    BARRIER.d_min,
    BARRIER.softmin_kappa,
    BARRIER.saturation,
)


def scene(seed, batch=60, num=6):
    """Agents and neighbours: far, near, touching and overlapping boxes, relative headings at,
    near and away from multiples of π/2, speeds 0 among them; masked slots hold NaN."""
    r = np.random.default_rng(seed)
    states = np.zeros((batch, 4))
    states[:, :2] = r.uniform(-30.0, 30.0, (batch, 2))
    states[:, 2] = np.where(r.random(batch) < 0.2, 0.0, r.uniform(0.0, 15.0, batch))
    states[:, 3] = r.uniform(-math.pi, math.pi, batch)
    dist = np.choose(
        r.integers(0, 4, (batch, num)), [r.uniform(0, s, (batch, num)) for s in (30, 8, 3, 0.5)]
    )
    bearing = r.uniform(-math.pi, math.pi, (batch, num))
    nbr = np.zeros((batch, num, 4))
    nbr[..., 0] = states[:, None, 0] + dist * np.cos(bearing)
    nbr[..., 1] = states[:, None, 1] + dist * np.sin(bearing)
    nbr[..., 2] = np.where(r.random((batch, num)) < 0.2, 0.0, r.uniform(0.0, 15.0, (batch, num)))
    quarter = 0.5 * math.pi * r.integers(-2, 3, (batch, num))
    jitter = np.choose(
        r.integers(0, 3, (batch, num)),
        [0.0, r.normal(0, 0.04, (batch, num)), r.uniform(-1, 1, (batch, num))],
    )
    nbr[..., 3] = states[:, None, 3] + quarter + jitter
    ext = np.stack((r.uniform(3.0, 6.0, batch), r.uniform(1.5, 2.2, batch)), -1)
    nbr_ext = np.stack((r.uniform(3.0, 6.0, (batch, num)), r.uniform(1.5, 2.2, (batch, num))), -1)
    mask = r.random((batch, num)) < 0.8
    nbr[~mask] = np.nan  # padding is never read
    nbr_ext[~mask] = np.nan
    return states, ext, nbr, nbr_ext, mask


@pytest.mark.parametrize("seed", range(3))
def test_indexed_rows_equal_the_kernel_on_gathered_turned_copies(seed):
    states, ext, nbr, nbr_ext, mask = scene(seed)
    b, n = np.nonzero(mask)
    flat = nbr.reshape(-1, 4), nbr_ext.reshape(-1, 2)
    r = np.random.default_rng(seed)
    rows = 3 * b.shape[0]
    pick = r.integers(0, b.shape[0], rows)
    turn = np.where(r.random(rows) < 0.5, r.normal(0.0, 0.05, rows), ONE_SIDED)
    plain = b.shape[0] // 2
    got = barrier_terms_indexed(
        states, flat[0], ext, flat[1], b[pick], (b * mask.shape[1] + n)[pick], turn, plain, *PARAMS
    )
    xi = states[b[pick]]
    xi[plain:, 3] += turn[plain:]
    want = barrier_terms_packed(xi, nbr[b, n][pick], ext[b[pick]], nbr_ext[b, n][pick], *PARAMS)
    assert np.array_equal(got, want)
    # and the torch path on the same turned copies (independent formulas; float64 rounding).
    # Where the boxes overlap at a heading on a kink, ∂h/∂θ is a subgradient at tied edges and
    # the two paths may pick different ones: the heading columns are compared apart from those
    torch_path = packed_terms(
        xi, nbr[b, n][pick], ext[b[pick]], nbr_ext[b, n][pick], BarrierConfig(backend="torch")
    )
    position = [0, 1, 2, 3, 5, 6, 7, 9]
    np.testing.assert_allclose(got[:, position], torch_path[:, position], rtol=0, atol=1e-9)
    apart = got[:, 0] > 0.0
    assert apart.mean() > 0.2
    np.testing.assert_allclose(got[apart], torch_path[apart], rtol=0, atol=1e-9)


def gathered_groups(states, ext, nbr, nbr_ext, mask, cfg, gamma):
    """(b, n, packed, offset) per group, each group from its own kernel call on gathered pairs
    with turned copies of agent i's state, the kink branches made one-sided in numpy."""
    b, n = np.nonzero(mask)
    xi, xj, ei, ej = states[b], nbr[b, n], ext[b], nbr_ext[b, n]
    share = np.zeros(b.shape[0]) if gamma is None else gamma[b, n]
    packed = barrier_terms_packed(xi, xj, ei, ej, *PARAMS)
    groups = [(b, n, packed, share)]
    psi = xj[:, 3] - xi[:, 3]
    delta = psi - np.round(psi / (0.5 * math.pi)) * (0.5 * math.pi)
    near = np.flatnonzero(np.abs(delta) <= cfg.kink_margin)
    for side in (1.0, -1.0):
        shift = delta[near] + side * ONE_SIDED
        turned = xi[near].copy()
        turned[:, 3] += shift
        branch = barrier_terms_packed(turned, xj[near], ei[near], ej[near], *PARAMS)
        branch[:, 0] = np.minimum(packed[near, 0], branch[:, 0] - branch[:, 4] * shift)
        v_i = xi[near, 2:3] * np.stack((np.cos(xi[near, 3]), np.sin(xi[near, 3])), -1)
        v_j = xj[near, 2:3] * np.stack((np.cos(xj[near, 3]), np.sin(xj[near, 3])), -1)
        branch[:, 9] = (branch[:, 1:3] * v_i).sum(-1) + (branch[:, 5:7] * v_j).sum(-1)
        groups.append((b[near], n[near], branch, share[near]))
    if cfg.heading_margin > 0:
        for sign in (1.0, -1.0):
            turned = xi.copy()
            turned[:, 3] += sign * cfg.heading_margin
            groups.append((b, n, barrier_terms_packed(turned, xj, ei, ej, *PARAMS), share))
    out = []
    for gb, gn, p, g in groups:
        if cfg.mode == "worst_case":
            box, lg_j = cfg.other_bounds, p[:, 7:9]
            low = np.array((box.accel[0], box.yaw_rate[0]))
            high = np.array((box.accel[1], box.yaw_rate[1]))
            offset = cfg.alpha * p[:, 0] + p[:, 9] + np.minimum(lg_j * low, lg_j * high).sum(-1)
        else:
            offset = 0.5 * (cfg.alpha * p[:, 0] + p[:, 9]) - g
        out.append((gb, gn, p, offset))
    return out


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize(
    "cfg",
    [
        FilterConfig(),
        FilterConfig(heading_margin=0.08),
        FilterConfig(mode="worst_case"),
        FilterConfig(mode="learned"),
    ],
)
def test_row_groups_equal_groups_from_gathered_evaluations(seed, cfg):
    assert cfg.barrier == BARRIER
    states, ext, nbr, nbr_ext, mask = scene(seed)
    gamma = np.random.default_rng(seed).random(mask.shape) if cfg.mode == "learned" else None
    got = row_groups(states, ext, nbr, nbr_ext, mask, cfg, gamma)
    want = gathered_groups(states, ext, nbr, nbr_ext, mask, cfg, gamma)
    assert len(got) == len(want) == 3 + 2 * (cfg.heading_margin > 0)
    assert got[1].b.shape[0] > 0  # some pairs have kink rows
    for group, (b, n, packed, offset) in zip(got, want, strict=True):
        assert np.array_equal(group.b, b) and np.array_equal(group.n, n)
        assert np.array_equal(group.packed, packed)
        assert np.array_equal(group.offset, offset)


@pytest.mark.parametrize(
    ("where", "value", "message"),
    [
        ("states", np.nan, "state_i or state_j contains NaN or inf"),
        ("nbr", np.inf, "state_i or state_j contains NaN or inf"),
        ("ext", np.nan, "extent_i or extent_j contains NaN or inf"),
        ("nbr_ext", -1.0, r"box extents \(length, width\) must be > 0"),
    ],
)
def test_bad_values_in_a_used_pair_are_refused_and_padding_is_not_read(where, value, message):
    arrays = dict(zip(("states", "ext", "nbr", "nbr_ext"), scene(0)[:4], strict=True))
    mask = scene(0)[4]
    b, n = np.argwhere(mask)[0]
    target = arrays[where]
    if where in ("states", "ext"):
        target[b, 0] = value
    else:
        target[b, n, 0] = value
    with pytest.raises(ValueError, match=message):
        row_groups(*arrays.values(), mask, FilterConfig(), None)
    unused = mask.copy()
    unused[b] = False  # agent b's pairs unused: its bad values are padding
    if where in ("states", "ext"):
        row_groups(*arrays.values(), unused, FilterConfig(), None)
    else:
        unused[b] = mask[b]
        unused[b, n] = False
        row_groups(*arrays.values(), unused, FilterConfig(), None)
