"""The control filter's ``extra`` rows (affine rows lg·u + offset ≥ 0 at a weight) and its numpy
interface: extra rows and road rows are one mechanism, and numpy in gives numpy out with the
values of the torch interface."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from racbf.control import FilterConfig, SafetyFilter, constraint_rows
from racbf.control.qp import solve_arrays
from racbf.control.road import RoadConfig, RoadRows
from racbf.control.rows import AffineRows
from tests.control.test_filter import random_scene

# one row per neighbour (no kink rows) and the slack QP's own input: the rows of the QP are
# then constraint_rows' and the extra rows, nothing else
PLAIN = FilterConfig(kink_margin=-1.0, keep_braking=False)


def extra_rows(batch: int, seed: int = 3) -> AffineRows:
    """Random rows on (a, ω), some padding."""
    rng = np.random.default_rng(seed)
    lg = rng.normal(size=(batch, 3, 2)) * np.array([1.0, 4.0])
    offset = rng.normal(size=(batch, 3)) * 2.0
    mask = rng.random((batch, 3)) < 0.8
    return AffineRows(lg, offset, mask)


@pytest.mark.parametrize("weight", [1.0, 0.2])
def test_extra_rows_enter_the_qp_at_their_weight(weight):
    """u of the filter with extra rows is the slack QP over the pair rows and the extra rows
    multiplied by their weight, solved by Clarabel apart."""
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(4, batch=12, num=4)
    rows = constraint_rows(states, ext, nbr, nbr_ext, mask, PLAIN)
    extra = extra_rows(12)._replace(weight=weight)
    out = SafetyFilter(PLAIN)(states, ext, nbr, nbr_ext, mask, u_des, extra=[extra])
    lg = np.concatenate((rows.lg.numpy(), weight * extra.lg), 1)
    offset = np.concatenate((rows.offset.numpy(), weight * extra.offset), 1)
    used = np.concatenate((mask.numpy(), extra.mask), 1)
    lg, offset = np.where(used[..., None], lg, 0.0), np.where(used, offset, 0.0)
    ref, _, _ = solve_arrays(u_des.numpy(), lg, offset, used, solver="clarabel", tolerance=1e-10)
    np.testing.assert_allclose(out.u.numpy(), ref, atol=1e-6)
    value = (extra.lg * out.u.numpy()[:, None]).sum(-1) + extra.offset
    expected = np.where(extra.mask, np.maximum(-value, 0.0), 0.0).sum(-1)
    np.testing.assert_allclose(out.extra_slack.numpy(), expected, atol=1e-12)
    assert (expected > 1e-6).any()  # some extra rows bind or need slack


def test_road_rows_are_extra_rows_of_the_road_priority():
    """The same rows passed as ``road`` or as extra rows of weight ``road.priority`` give the
    same input, bit for bit, whatever the options for infeasible agents."""
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(8, batch=10, num=4, spread=6.0)
    rows = extra_rows(10, seed=5)
    road = RoadRows(rows.lg, rows.offset, rows.mask, np.zeros(rows.mask.shape))
    for cfg in (
        FilterConfig(),
        FilterConfig(mode="worst_case", road_first=("worst_case",)),
        FilterConfig(mode="worst_case", least_violation=("worst_case",)),
        FilterConfig(neighbour_slack=("even_split",)),
    ):
        cfg = replace(cfg, road=RoadConfig(priority=0.5))
        as_road = SafetyFilter(cfg)(states, ext, nbr, nbr_ext, mask, u_des, road=road)
        as_extra = SafetyFilter(cfg)(
            states, ext, nbr, nbr_ext, mask, u_des, extra=[rows._replace(weight=0.5)]
        )
        assert torch.equal(as_road.u, as_extra.u)
        assert torch.equal(as_road.road_slack, as_extra.extra_slack)


def test_a_wall_row_holds_the_acceleration():
    """An extra row a ≤ 0 (lg = (−1, 0), offset 0) stops an ego that wants to accelerate."""
    states, ext, nbr, nbr_ext, _, u_des = random_scene(1, batch=5, num=3)
    nobody = torch.zeros(5, 3, dtype=torch.bool)
    wall = AffineRows(np.tile([[[-1.0, 0.0]]], (5, 1, 1)), np.zeros((5, 1)), np.ones((5, 1), bool))
    free = SafetyFilter()(states, ext, nbr, nbr_ext, nobody, u_des)
    held = SafetyFilter()(states, ext, nbr, nbr_ext, nobody, u_des, extra=[wall])
    go = u_des[:, 0] > 0
    assert go.any() and torch.equal(free.u, u_des)
    assert (held.u[go, 0].abs() <= 1e-9).all() and torch.equal(held.u[~go], u_des[~go])


def test_numpy_in_gives_numpy_out_with_the_torch_values():
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(2, batch=7, num=5, spread=7.0)
    gamma = torch.linspace(-0.5, 0.5, 35, dtype=torch.float64).reshape(7, 5)
    cfg = FilterConfig(mode="learned")
    t_out = SafetyFilter(cfg)(states, ext, nbr, nbr_ext, mask, u_des, gamma)
    arrays = [a.numpy() for a in (states, ext, nbr, nbr_ext, mask, u_des, gamma)]
    n_out = SafetyFilter(cfg)(*arrays)
    for name in ("u", "slack", "intervention", "constraint", "converged"):
        got, want = getattr(n_out, name), getattr(t_out, name)
        assert isinstance(got, np.ndarray) and isinstance(want, torch.Tensor)
        np.testing.assert_array_equal(got, want.numpy())
    assert isinstance(n_out.rows.lg, np.ndarray)
    np.testing.assert_array_equal(n_out.rows.offset, t_out.rows.offset.numpy())


def test_bad_extra_rows_are_refused():
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(2, batch=3, num=2)
    rows = extra_rows(3)
    f = SafetyFilter()
    with pytest.raises(ValueError, match="extra rows must be"):
        f(states, ext, nbr, nbr_ext, mask, u_des, extra=[rows._replace(lg=rows.lg[:, :2])])
    with pytest.raises(ValueError, match="weight must be > 0"):
        f(states, ext, nbr, nbr_ext, mask, u_des, extra=[rows._replace(weight=0.0)])
    bad = rows.offset.copy()
    bad[rows.mask] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        f(states, ext, nbr, nbr_ext, mask, u_des, extra=[rows._replace(offset=bad)])
