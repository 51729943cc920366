"""The safety filter: constraint rows, modes, batching, worst case vs even split."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from racbf.barrier import barrier_terms
from racbf.constraints import (
    InputBounds,
    centralized_constraint,
    ra_cbf_constraint,
    worst_case_constraint,
)
from racbf.control import (
    FilterConfig,
    SafetyFilter,
    constraint_rows,
    scene_neighbours,
)

F64 = torch.float64


def random_scene(seed, batch=6, num=5, spread=12.0):
    """Agents with neighbours around them (some overlapping flows), ~70 % of slots used."""
    g = torch.Generator().manual_seed(seed)
    states = torch.randn(batch, 4, generator=g, dtype=F64) * torch.tensor(
        [3.0, 3.0, 5.0, 0.3], dtype=F64
    )
    states[:, 2] += 8.0
    offsets = torch.randn(batch, num, 4, generator=g, dtype=F64) * torch.tensor(
        [spread, spread / 3, 5.0, 0.5], dtype=F64
    )
    nbr = states.unsqueeze(1) + offsets
    ext = torch.tensor([4.5, 1.9], dtype=F64) + torch.rand(batch, 2, generator=g, dtype=F64)
    nbr_ext = torch.tensor([4.0, 1.8], dtype=F64) + torch.rand(
        batch, num, 2, generator=g, dtype=F64
    )
    mask = torch.rand(batch, num, generator=g) < 0.7
    u_des = torch.randn(batch, 2, generator=g, dtype=F64) * torch.tensor([2.0, 0.2], dtype=F64)
    return states, ext, nbr, nbr_ext, mask, u_des + torch.tensor([1.0, 0.0], dtype=F64)


def pair_terms(states, ext, nbr, nbr_ext, b, n):
    return barrier_terms(states[b], nbr[b, n], ext[b], nbr_ext[b, n])


@pytest.mark.parametrize("mode", ["even_split", "learned", "worst_case"])
def test_rows_match_the_constraints_pair_by_pair(mode):
    states, ext, nbr, nbr_ext, mask, _ = random_scene(0)
    nbr[~mask] = float("nan")  # padding is never read
    gamma = torch.randn(mask.shape, dtype=F64) if mode == "learned" else None
    cfg = FilterConfig(mode=mode)
    rows = constraint_rows(states, ext, nbr, nbr_ext, mask, cfg, gamma)
    u = torch.tensor([0.7, -0.3], dtype=F64)
    for b, n in np.ndindex(*mask.shape):
        if not mask[b, n]:
            assert rows.offset[b, n] == 0 and (rows.lg[b, n] == 0).all()
            continue
        terms = pair_terms(states, ext, nbr, nbr_ext, b, n)
        if mode == "worst_case":
            expected = worst_case_constraint(terms, u, 0.5, InputBounds())
        else:
            expected = ra_cbf_constraint(terms, u, 0.0 if gamma is None else gamma[b, n], 0.5)
        got = (rows.lg[b, n] * u).sum() + rows.offset[b, n]
        torch.testing.assert_close(got, expected, atol=1e-12, rtol=0)
        torch.testing.assert_close(rows.terms.h[b, n], terms.h, atol=1e-12, rtol=0)


def test_gamma_is_required_for_learned_and_refused_elsewhere():
    states, ext, nbr, nbr_ext, mask, _ = random_scene(1)
    gamma = torch.zeros(mask.shape, dtype=F64)
    with pytest.raises(ValueError, match="gamma"):
        constraint_rows(states, ext, nbr, nbr_ext, mask, FilterConfig(mode="learned"))
    with pytest.raises(ValueError, match="gamma"):
        constraint_rows(states, ext, nbr, nbr_ext, mask, FilterConfig(mode="even_split"), gamma)


def test_learned_with_zero_gamma_is_even_split_and_gamma_shifts_the_offset():
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(2)
    even = SafetyFilter(FilterConfig(mode="even_split"))(states, ext, nbr, nbr_ext, mask, u_des)
    learned = SafetyFilter(FilterConfig(mode="learned"))
    same = learned(states, ext, nbr, nbr_ext, mask, u_des, torch.zeros(mask.shape, dtype=F64))
    torch.testing.assert_close(same.u, even.u, atol=0, rtol=0)
    gamma = torch.rand(mask.shape, dtype=F64)
    shifted = learned(states, ext, nbr, nbr_ext, mask, u_des, gamma)
    torch.testing.assert_close(
        shifted.rows.offset, torch.where(mask, even.rows.offset - gamma, 0.0)
    )


def test_none_returns_u_des_clipped():
    states, ext, nbr, nbr_ext, mask, _ = random_scene(3, batch=3)
    u_des = torch.tensor([[1.5, 0.1], [20.0, -3.0], [-0.25, 0.7]], dtype=F64)
    out = SafetyFilter(FilterConfig(mode="none"))(states, ext, nbr, nbr_ext, mask, u_des)
    expected = u_des.clone()
    expected[1] = torch.tensor([9.0, -np.pi / 4], dtype=F64)
    assert torch.equal(out.u, expected)
    even_rows = constraint_rows(states, ext, nbr, nbr_ext, mask, FilterConfig())
    value = (even_rows.lg * expected.unsqueeze(1)).sum(-1) + even_rows.offset
    torch.testing.assert_close(out.constraint, torch.where(mask, value, torch.inf))


@pytest.mark.parametrize("mode", ["even_split", "worst_case"])
def test_result_fields_and_constraints_at_the_filtered_input(mode):
    """Feasible agents meet every constraint (recomputed pair by pair); fields agree.

    The paper's single row per pair (kink rows off); with them, each pair's reported constraint
    is the least of its rows, so never above the single row's value.
    """
    feasible = 0
    for seed in range(4):
        states, ext, nbr, nbr_ext, mask, u_des = random_scene(10 + seed, batch=16, spread=8.0)
        # the slack QP's input by both solvers (least_violation: test_least_violation.py)
        single = FilterConfig(mode=mode, kink_margin=-1.0, least_violation=())
        fast = SafetyFilter(single)(states, ext, nbr, nbr_ext, mask, u_des)
        clar = SafetyFilter(replace(single, solver="clarabel"))(
            states, ext, nbr, nbr_ext, mask, u_des
        )
        kinked = SafetyFilter(FilterConfig(mode=mode))(states, ext, nbr, nbr_ext, mask, u_des)
        rows = constraint_rows(states, ext, nbr, nbr_ext, mask, FilterConfig(mode=mode))
        at_kinked = (rows.lg * kinked.u.unsqueeze(1)).sum(-1) + rows.offset
        assert bool((kinked.constraint[mask] <= at_kinked[mask] + 1e-12).all())
        torch.testing.assert_close(fast.u, clar.u, atol=1e-6, rtol=0)
        torch.testing.assert_close(fast.intervention, (fast.u - u_des).norm(dim=-1))
        for b, n in np.ndindex(*mask.shape):
            if not mask[b, n]:
                assert fast.constraint[b, n] == torch.inf and fast.slack[b, n] == 0
                continue
            terms = pair_terms(states, ext, nbr, nbr_ext, b, n)
            value = (
                worst_case_constraint(terms, fast.u[b])
                if mode == "worst_case"
                else ra_cbf_constraint(terms, fast.u[b], 0.0)
            )
            torch.testing.assert_close(fast.constraint[b, n], value, atol=1e-12, rtol=0)
            torch.testing.assert_close(fast.slack[b, n], torch.clamp(-value, min=0.0))
        ok = fast.slack.sum(-1) == 0
        feasible += int(ok.sum())
        assert (fast.constraint[ok] >= -1e-12).all()
    assert feasible >= 10


def test_worst_case_is_more_restrictive_exactly_when_the_other_can_take_its_share():
    """Worst-case offset − even-split offset = ½(αh + L_f h) + min_{u_j} L_{g_j}h·u_j =: m.

    So the worst-case set {u_i: L_{g_i}h·u_i + o_wc ≥ 0} is inside the even-split one iff m ≤ 0
    (the other agent's most helpful input can cover the even share), and larger where m > 0
    (e.g. separating agents: the even split asks each for half of a large slack, the worst case
    only for what the other cannot undo). Checked on sampled u_i; the worst case must also
    imply the centralized condition (eq. 4) for every u_j in the box (its box corners).
    """
    states, ext, nbr, nbr_ext, mask, _ = random_scene(5, batch=40, num=6, spread=10.0)
    mask = torch.ones_like(mask)
    wc = constraint_rows(states, ext, nbr, nbr_ext, mask, FilterConfig(mode="worst_case"))
    es = constraint_rows(states, ext, nbr, nbr_ext, mask, FilterConfig(mode="even_split"))
    t = wc.terms
    box = InputBounds()
    lo, hi = box.lower(t.h), box.upper(t.h)
    helpful = torch.minimum(t.lg_j_h * lo, t.lg_j_h * hi).sum(-1)
    m = 0.5 * (0.5 * t.h + t.lf_h) + helpful
    g = torch.Generator().manual_seed(0)
    u = lo + (hi - lo) * torch.rand(500, 1, 1, 2, generator=g, dtype=F64)
    meets_wc = (wc.lg * u).sum(-1) + wc.offset >= 0
    meets_es = (es.lg * u).sum(-1) + es.offset >= 0
    subset = m <= 0
    assert subset.float().mean() > 0.2 and (~subset).float().mean() > 0.2
    assert not (meets_wc & ~meets_es)[:, subset].any()
    assert (meets_wc & ~meets_es)[:, ~subset].any()
    for corner in ((a, w) for a in box.accel for w in box.yaw_rate):
        central = centralized_constraint(t, u, torch.tensor(corner, dtype=F64).expand_as(u))
        assert (central[meets_wc] >= -1e-9).all()


def test_worst_case_intervenes_at_least_as_much_when_its_set_is_a_subset():
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(6, batch=300, num=1, spread=8.0)
    wc = SafetyFilter(FilterConfig(mode="worst_case"))(states, ext, nbr, nbr_ext, mask, u_des)
    es = SafetyFilter(FilterConfig(mode="even_split"))(states, ext, nbr, nbr_ext, mask, u_des)
    t = wc.rows.terms
    helpful = (
        torch.minimum(t.lg_j_h * -9.0, t.lg_j_h * 9.0)[..., 0]
        + torch.minimum(t.lg_j_h * -np.pi / 4, t.lg_j_h * np.pi / 4)[..., 1]
    )
    subset = torch.where(mask, 0.5 * (0.5 * t.h + t.lf_h) + helpful <= 0, True).all(-1)
    comparable = subset & mask.any(-1) & (wc.slack.sum(-1) == 0)
    assert comparable.sum() >= 10
    assert (wc.intervention[comparable] >= es.intervention[comparable] - 1e-9).all()
    assert (wc.intervention[comparable] > es.intervention[comparable] + 1e-3).any()


def test_scene_filter_in_one_call_equals_agent_by_agent():
    g = torch.Generator().manual_seed(4)
    states = torch.randn(7, 4, generator=g, dtype=F64) * torch.tensor(
        [8.0, 4.0, 4.0, 0.5], dtype=F64
    )
    ext = torch.tensor([[4.5, 1.9]], dtype=F64).expand(7, 2)
    present = torch.tensor([True, True, False, True, True, True, True])
    nb = scene_neighbours(states, ext, present, max_distance=15.0)
    assert nb.states.shape == (7, 6, 4)
    for a, k in np.ndindex(7, 6):
        j = int(nb.index[a, k])
        assert j != a and torch.equal(nb.states[a, k], states[j])
        far = (states[j, :2] - states[a, :2]).norm() > 15.0
        assert bool(nb.mask[a, k]) == (bool(present[j]) and bool(present[a]) and not far)
    u_des = torch.tensor([[2.0, 0.1]], dtype=F64).expand(7, 2)
    filt = SafetyFilter(FilterConfig())
    batched = filt(states, ext, nb.states, nb.extents, nb.mask, u_des)
    for a in range(7):
        alone = filt(
            states[a : a + 1],
            ext[a : a + 1],
            nb.states[a : a + 1],
            nb.extents[a : a + 1],
            nb.mask[a : a + 1],
            u_des[a : a + 1],
        )
        torch.testing.assert_close(alone.u[0], batched.u[a], atol=1e-12, rtol=0)


def test_heading_margin_rows_hold_at_both_shifted_headings():
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(8, batch=12, spread=8.0)
    cfg = FilterConfig(heading_margin=0.05)
    out = SafetyFilter(cfg)(states, ext, nbr, nbr_ext, mask, u_des)
    ok = out.slack.sum(-1) == 0
    assert ok.sum() >= 3
    for sign in (1.0, -1.0):
        turned = states.clone()
        turned[:, 3] += sign * 0.05
        rows = constraint_rows(turned, ext, nbr, nbr_ext, mask, cfg)
        value = (rows.lg * out.u.unsqueeze(1)).sum(-1) + rows.offset
        assert (value[ok] >= -1e-12).all()
        assert (torch.where(mask, value, torch.inf) >= out.constraint - 1e-12).all()


def test_float32_scene_and_bad_config():
    states, ext, nbr, nbr_ext, mask, u_des = (
        x.float() if x.is_floating_point() else x for x in random_scene(9)
    )
    out = SafetyFilter()(states, ext, nbr, nbr_ext, mask, u_des)
    assert out.u.dtype == torch.float32 and out.slack.shape == mask.shape
    with pytest.raises(ValueError, match="mode"):
        FilterConfig(mode="robust")
    with pytest.raises(ValueError, match="solver"):
        FilterConfig(solver="gurobi")
    with pytest.raises(ValueError, match="nbr_states"):
        SafetyFilter()(states, ext, nbr[:, :2], nbr_ext, mask, u_des)


def test_kink_rows_carry_both_one_sided_heading_derivatives():
    """Car following (parallel faces): the two extra rows hold ∂h/∂θ_i from either side,
    checked against finite differences of h itself (torch path), and they differ in sign."""
    from racbf.barrier import BarrierConfig, pairwise_barrier
    from racbf.control.filter import kink_rows

    state = torch.tensor([[0.0, 0.3, 12.0, 0.02]], dtype=F64)
    nbr = torch.tensor([[[9.0, 0.0, 6.0, 0.0]]], dtype=F64)  # kink at θ_i = 0, 0.02 away
    ext = torch.tensor([[4.5, 1.9]], dtype=F64)
    nbr_ext = torch.tensor([[[4.5, 1.9]]], dtype=F64)
    mask = torch.ones(1, 1, dtype=torch.bool)
    (plus, minus), near = kink_rows(state, ext, nbr, nbr_ext, mask, FilterConfig())
    assert bool(near.all())
    torch_cfg = BarrierConfig(backend="torch")

    def h_at(theta):
        x = state[0].clone()
        x[3] = theta
        return float(pairwise_barrier(x, nbr[0, 0], ext[0], nbr_ext[0, 0], torch_cfg))

    step = 1e-5
    right = (h_at(step) - h_at(0.0)) / step
    left = (h_at(0.0) - h_at(-step)) / step
    assert float(plus.lg[0, 0, 1]) == pytest.approx(right, rel=1e-3, abs=1e-6)
    assert float(minus.lg[0, 0, 1]) == pytest.approx(left, rel=1e-3, abs=1e-6)
    assert right < 0.0 < left  # a concave kink: turning either way lowers h
    # away from any kink no extra row is used
    far = nbr.clone()
    far[..., 3] = 0.5
    assert not bool(kink_rows(state, ext, far, nbr_ext, mask, FilterConfig())[1].any())


def test_acceleration_cost_weighs_yaw_rate_by_speed_squared():
    """One row a·u + b ≥ 0 active: the weighted projection splits the correction by 1/W."""
    cfg = FilterConfig(cost="acceleration", lateral_weight=1.0, speed_floor=1.0, kink_margin=-1)
    states = torch.tensor([[0.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.2, 0.0]], dtype=F64)
    weights = cfg.weights(states)
    np.testing.assert_allclose(weights, [[1.0, 100.0], [1.0, 1.0]])
    from racbf.control import solve_filter_qp

    lg = torch.tensor([[[1.0, 1.0]], [[1.0, 1.0]]], dtype=F64)
    off = torch.tensor([[-1.0], [-1.0]], dtype=F64)
    u = solve_filter_qp(torch.zeros(2, 2, dtype=F64), lg, off, input_weights=weights).u
    # min w_a x² + w_ω y² s.t. x + y = 1  ->  (x, y) ∝ (1/w_a, 1/w_ω)
    np.testing.assert_allclose(u[0], [100 / 101, 1 / 101], atol=1e-9)
    np.testing.assert_allclose(u[1], [0.5, 0.5], atol=1e-9)
