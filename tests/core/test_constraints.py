import itertools
import math

import pytest
import torch

from racbf.barrier import barrier_terms
from racbf.constraints import (
    InputBounds,
    centralized_constraint,
    ra_cbf_constraint,
    ra_cbf_constraint_n,
    worst_case_constraint,
)
from tests.core.test_barrier import _pairs


def _terms(n=500, seed=0):
    xi, xj, ei, ej = _pairs(n, seed=seed, spread=4.0)
    return barrier_terms(xi, xj, ei, ej)


def _uniform_inputs(n, bounds, gen):
    lo = torch.tensor([bounds.accel[0], bounds.yaw_rate[0]], dtype=torch.float64)
    hi = torch.tensor([bounds.accel[1], bounds.yaw_rate[1]], dtype=torch.float64)
    return lo + (hi - lo) * torch.rand(n, 2, generator=gen, dtype=torch.float64)


def test_default_bounds_are_the_authors():
    b = InputBounds()
    assert b.accel == (-9.0, 9.0) and b.yaw_rate == pytest.approx((-math.pi / 4, math.pi / 4))


def test_ra_cbf_formula():
    t = _terms(50)
    u = torch.full((50, 2), 0.3, dtype=torch.float64)
    gamma = torch.linspace(-1, 1, 50, dtype=torch.float64)
    expected = t.lg_i_h[:, 0] * 0.3 + t.lg_i_h[:, 1] * 0.3 + 0.5 * (0.5 * t.h + t.lf_h) - gamma
    torch.testing.assert_close(ra_cbf_constraint(t, u, gamma, alpha=0.5), expected)


def test_worst_case_takes_the_minimum_over_the_box_corners():
    t = _terms(200, seed=1)
    bounds = InputBounds()
    u_i = torch.zeros(200, 2, dtype=torch.float64)
    got = worst_case_constraint(t, u_i, alpha=0.5, other_bounds=bounds)
    corners = list(itertools.product(bounds.accel, bounds.yaw_rate))
    brute = (
        torch.stack(
            [
                centralized_constraint(t, u_i, torch.tensor(c, dtype=torch.float64).expand(200, 2))
                for c in corners
            ]
        )
        .min(0)
        .values
    )
    torch.testing.assert_close(got, brute)


def test_theorem_2_agents_meeting_their_shares_meet_the_centralized_condition():
    """Both agents satisfy eq. 8 and γ_i + γ_j ≥ 0  ⇒  eq. 4 holds (Theorem 2)."""
    gen = torch.Generator().manual_seed(2)
    t = _terms(4000, seed=2)
    bounds = InputBounds()
    gamma_i = torch.randn(4000, generator=gen, dtype=torch.float64)
    gamma_j = -gamma_i + torch.rand(4000, generator=gen, dtype=torch.float64)  # sum ≥ 0
    u_i, u_j = _uniform_inputs(4000, bounds, gen), _uniform_inputs(4000, bounds, gen)
    ok = (ra_cbf_constraint(t, u_i, gamma_i) >= 0) & (
        ra_cbf_constraint(t.swapped(), u_j, gamma_j) >= 0
    )
    assert ok.sum() > 500  # enough cases where both agents comply
    central = centralized_constraint(t, u_i, u_j)
    assert bool((central[ok] >= -1e-12).all())
    # and the converse fails without the Σγ ≥ 0 property: some violations appear
    gamma_j_bad = -gamma_i - 2.0
    ok_bad = (ra_cbf_constraint(t, u_i, gamma_i) >= 0) & (
        ra_cbf_constraint(t.swapped(), u_j, gamma_j_bad) >= 0
    )
    assert bool((central[ok_bad] < 0).any())


def test_worst_case_compliance_implies_safety_against_any_other_input():
    gen = torch.Generator().manual_seed(3)
    t = _terms(2000, seed=3)
    u_i = _uniform_inputs(2000, InputBounds(), gen)
    u_j = _uniform_inputs(2000, InputBounds(), gen)
    ok = worst_case_constraint(t, u_i) >= 0
    assert ok.sum() > 100
    assert bool((centralized_constraint(t, u_i, u_j)[ok] >= -1e-12).all())


def test_n_agent_form_reduces_to_the_pairwise_one():
    t = _terms(100, seed=4)
    u = torch.randn(100, 2, dtype=torch.float64)
    g = torch.randn(100, dtype=torch.float64)
    torch.testing.assert_close(
        ra_cbf_constraint_n(t.lg_i_h, u, t.h, t.lf_h, g, num_agents=2), ra_cbf_constraint(t, u, g)
    )
    with pytest.raises(ValueError):
        ra_cbf_constraint_n(t.lg_i_h, u, t.h, t.lf_h, g, num_agents=0)
