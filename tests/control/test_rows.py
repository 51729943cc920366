"""The filter's one-kernel row building against rows assembled pair by pair with the torch
barrier (an independent path: autograd-free torch formulas, not the compiled kernel)."""

import math

import numpy as np
import pytest
import torch

from racbf.barrier import BarrierConfig, barrier_terms
from racbf.control import FilterConfig, SafetyFilter, solve_filter_qp
from racbf.dynamics import drift

F64 = torch.float64
TORCH = BarrierConfig(backend="torch")
SEEDS = range(2)


def near_parallel_scene(seed, batch=4, num=4):
    """Agents and neighbours whose relative headings sit within ±0.06 rad of a multiple of π/2
    (so kink rows are used), some slots masked."""
    g = torch.Generator().manual_seed(seed)
    states = torch.randn(batch, 4, generator=g, dtype=F64) * torch.tensor([2.0, 2.0, 3.0, 0.5])
    states[:, 2] += 10.0
    nbr = states[:, None] + torch.randn(batch, num, 4, generator=g, dtype=F64) * torch.tensor(
        [7.0, 2.5, 4.0, 0.0]
    )
    quarter = torch.randint(-1, 3, (batch, num), generator=g).to(F64) * (math.pi / 2)
    nbr[..., 3] = (
        states[:, None, 3] + quarter + 0.06 * (2 * torch.rand(batch, num, generator=g) - 1)
    )
    ext = torch.tensor([4.5, 1.9], dtype=F64).expand(batch, 2)
    nbr_ext = torch.tensor([4.2, 1.8], dtype=F64).expand(batch, num, 2)
    mask = torch.rand(batch, num, generator=g) < 0.8
    u_des = torch.randn(batch, 2, generator=g, dtype=F64) * torch.tensor([2.0, 0.3]) + 1.0
    return states, ext, nbr, nbr_ext, mask, u_des


def reference_rows(states, ext, nbr, nbr_ext, mask, cfg, gamma):
    """Rows [B, N·R] built pair by pair: actual, kink₊, kink₋, θ ± heading_margin."""
    batch, num = mask.shape
    lgs, offsets, used = [], [], []
    for b in range(batch):
        lg_b, off_b, used_b = [], [], []
        for n in range(num):
            xi, xj, ei, ej = states[b], nbr[b, n], ext[b], nbr_ext[b, n]
            g = 0.0 if gamma is None else float(gamma[b, n])
            actual = barrier_terms(xi, xj, ei, ej, TORCH)
            rows = [(actual.lg_i_h, 0.5 * (cfg.alpha * actual.h + actual.lf_h) - g)]
            psi = float(xj[3] - xi[3])
            delta = psi - round(psi / (math.pi / 2)) * (math.pi / 2)
            kink = abs(delta) <= cfg.kink_margin
            for side in (1.0, -1.0):
                shifted = xi.clone()
                shifted[3] += delta + side * 1e-6
                t = barrier_terms(shifted, xj, ei, ej, TORCH)
                h = torch.minimum(actual.h, t.h - t.grad_i[3] * (delta + side * 1e-6))
                lf = (t.grad_i * drift(xi)).sum() + (t.grad_j * drift(xj)).sum()
                rows.append((t.lg_i_h, 0.5 * (cfg.alpha * h + lf) - g) if kink else None)
            for sign in (1.0, -1.0):
                turned = xi.clone()
                turned[3] += sign * cfg.heading_margin
                t = barrier_terms(turned, xj, ei, ej, TORCH)
                rows.append((t.lg_i_h, 0.5 * (cfg.alpha * t.h + t.lf_h) - g))
            for row in rows:
                ok = bool(mask[b, n]) and row is not None
                lg_b.append(row[0] if ok else torch.zeros(2, dtype=F64))
                off_b.append(row[1] if ok else torch.zeros((), dtype=F64))
                used_b.append(ok)
        lgs.append(torch.stack(lg_b))
        offsets.append(torch.stack(off_b))
        used.append(used_b)
    return torch.stack(lgs), torch.stack(offsets), torch.tensor(used)


@pytest.mark.parametrize("mode", ["even_split", "learned"])
def test_filter_equals_the_qp_of_rows_built_pair_by_pair(mode):
    # the slack QP as it is: keep_braking re-solves some infeasible agents (test_keep_braking.py)
    cfg = FilterConfig(
        mode=mode, cost="acceleration", heading_margin=0.03, solver="clarabel", keep_braking=False
    )
    kinked = 0
    for seed in SEEDS:
        states, ext, nbr, nbr_ext, mask, u_des = near_parallel_scene(seed)
        g = torch.Generator().manual_seed(100 + seed)
        gamma = torch.randn(mask.shape, generator=g, dtype=F64) if mode == "learned" else None
        lg, offset, used = reference_rows(states, ext, nbr, nbr_ext, mask, cfg, gamma)
        kinked += int(used.reshape(*mask.shape, 5)[..., 1].sum())
        speed = np.maximum(np.abs(states[:, 2].numpy()), cfg.speed_floor)
        weights = np.stack((np.ones_like(speed), speed**2), -1)
        expected = solve_filter_qp(
            u_des, lg, offset, used, solver="clarabel", input_weights=weights, tolerance=1e-10
        ).u
        out = SafetyFilter(cfg)(states, ext, nbr, nbr_ext, mask, u_des, gamma)
        # the torch barrier and the kernel agree to ~1e-9; Clarabel (weights up to v² ~ 200)
        # to ~1e-6 relative on infeasible agents, whose slack ρ·s dominates the objective
        torch.testing.assert_close(out.u, expected, atol=1e-5, rtol=1e-6)
        value = (lg * out.u[:, None]).sum(-1) + offset
        worst = torch.where(used, value, torch.inf).reshape(*mask.shape, 5).min(-1).values
        torch.testing.assert_close(out.constraint, torch.where(mask, worst, torch.inf))
    assert kinked >= 10  # the kink rows were exercised


def test_owned_values_are_each_neighbours_worst_row_and_the_free_rows_violations() -> None:
    """:func:`racbf.control.rows.owned_values` against the same quantities formed in numpy."""
    from racbf.control.rows import owned_values

    rng = np.random.default_rng(3)
    batch, rows, num = 5, 23, 7
    lg, offset = rng.standard_normal((batch, rows, 2)), rng.standard_normal((batch, rows))
    used = rng.random((batch, rows)) < 0.8
    owner = rng.integers(-1, num, (batch, rows))
    u = rng.standard_normal((batch, 2))
    constraint, free = owned_values(lg, offset, used, owner, u, num)
    value = (lg * u[:, None, :]).sum(-1) + offset
    for b in range(batch):
        for n in range(num):
            mine = used[b] & (owner[b] == n)
            expected = value[b, mine].min() if mine.any() else np.inf
            assert constraint[b, n] == pytest.approx(expected, rel=1e-12, abs=1e-12)
        unowned = used[b] & (owner[b] < 0)
        np.testing.assert_allclose(
            free[b, unowned], np.maximum(-value[b, unowned], 0.0), 1e-12, 1e-12
        )
        assert (free[b, ~unowned] == 0.0).all()
