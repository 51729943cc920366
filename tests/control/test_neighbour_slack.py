"""Per-neighbour slack (``FilterConfig.neighbour_slack``): each neighbour's violation distance in
the cost's metric counts once in the ℓ1 slack penalty, whatever its number of rows and the size
of its gradients (:func:`racbf.control.qp.neighbour_rows`).

Checked against an independent solve: Clarabel on the QP with one slack variable per neighbour,
min ‖u − u_des‖²_W + ρ Σ_g s_g, s_g ≥ −(a_k·u + b_k)/‖W^-½ a_k‖ for every row k of g.
"""

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp
import torch

from racbf.constraints import InputBounds
from racbf.control import FilterConfig, SafetyFilter
from racbf.control.qp import DEFAULT_SLACK_PENALTY, neighbour_rows, solve_arrays

from .test_filter import random_scene
from .test_keep_braking import highway_overtaken
from .test_least_violation import two_edges

clarabel = pytest.importorskip("clarabel")

BOX = InputBounds()
F64 = torch.float64
ON = {"neighbour_slack": ("worst_case",)}


def per_neighbour_qp(u_des, a, b, groups, weights, rho):
    """Clarabel on the explicit one-slack-per-group QP of the module docstring (one agent:
    ``a [K, 2]``, ``b [K]``, ``groups [K]`` in 0..G−1, ``weights [2]``): u ``[2]``, solved."""
    num = groups.max() + 1
    dist = np.sqrt((a**2 / weights).sum(-1))  # ‖W^-½ a_k‖
    p = sp.csc_matrix(np.diag(np.r_[2.0 * weights, np.zeros(num)]))
    q = np.r_[-2.0 * weights * u_des, np.full(num, rho)]
    pick = np.eye(num)[groups]  # [K, G]: the slack of each row's group
    rows = np.concatenate(
        (
            np.c_[-a / dist[:, None], -pick],  # −a_k·u/‖a_k‖ − s_g ≤ b_k/‖a_k‖
            np.c_[np.zeros((num, 2)), -np.eye(num)],  # s ≥ 0
            np.c_[np.eye(2), np.zeros((2, num))],
            np.c_[-np.eye(2), np.zeros((2, num))],
        )
    )
    h = np.r_[
        b / dist, np.zeros(num), BOX.accel[1], BOX.yaw_rate[1], -BOX.accel[0], -BOX.yaw_rate[0]
    ]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-11
    settings.equilibrate_enable = False
    result = clarabel.DefaultSolver(
        p, q, sp.csc_matrix(rows), h, [clarabel.NonnegativeConeT(len(h))], settings
    ).solve()
    return np.asarray(result.x[:2]), str(result.status) == "Solved"


def grouped_objective(u, u_des, a, b, groups, weights, rho):
    """‖u − u_des‖²_W + ρ Σ_g max(0, max_{k∈g} −(a_k·u + b_k)/‖W^-½ a_k‖)."""
    dist = -(a @ u + b) / np.sqrt((a**2 / weights).sum(-1))
    worst = np.zeros(groups.max() + 1)
    np.maximum.at(worst, groups, dist)
    return float((weights * (u - u_des) ** 2).sum() + rho * worst.sum())


def random_neighbours(seed, batch=300, neighbours=5):
    """Each neighbour one random row repeated 1–3 times with random positive scales (as a
    neighbour's pair, kink and chord rows that coincide), per-agent weights (1, v²)."""
    rng = np.random.default_rng(seed)
    copies = rng.integers(1, 4, size=neighbours)
    groups = np.repeat(np.arange(neighbours), copies)
    base = rng.normal(size=(batch, neighbours, 2)) * rng.choice(
        [0.01, 0.3, 3.0], (batch, neighbours, 1)
    )
    offset = rng.normal(size=(batch, neighbours)) * 4.0 + 1.0
    scale = rng.choice([0.05, 1.0, 20.0], size=(batch, groups.size))
    a = base[:, groups] * scale[..., None]
    b = offset[:, groups] * scale
    weights = np.stack((np.ones(batch), rng.uniform(1.0, 30.0, batch) ** 2), -1)
    u_des = rng.normal(size=(batch, 2)) * np.array([4.0, 0.3])
    return u_des, a, b, groups, weights


@pytest.mark.parametrize("seed", [0, 1])
def test_fast_neighbour_rows_match_one_slack_per_neighbour(seed):
    u_des, a, b, groups, weights = random_neighbours(seed)
    mask = np.ones(b.shape, dtype=bool)
    rho = DEFAULT_SLACK_PENALTY
    qa, qb = neighbour_rows(a, b, mask, groups, weights)
    fast, slack, _ = solve_arrays(u_des, qa, qb, mask, input_weights=weights)
    old = solve_arrays(u_des, a, b, mask, input_weights=weights)[0]
    moved = 0
    for k in range(u_des.shape[0]):
        ref, solved = per_neighbour_qp(u_des[k], a[k], b[k], groups, weights[k], rho)
        assert solved
        f_fast = grouped_objective(fast[k], u_des[k], a[k], b[k], groups, weights[k], rho)
        f_ref = grouped_objective(ref, u_des[k], a[k], b[k], groups, weights[k], rho)
        assert f_fast <= f_ref + 1e-9 * (1.0 + abs(f_ref))
        # Clarabel's own accuracy: beyond 1e-6 apart, the fast input has the lower objective
        gap = np.abs(fast[k] - ref).max()
        assert gap <= 1e-6 or (gap <= 1e-4 and f_fast <= f_ref)
        moved += np.abs(old[k] - ref).max() > 1e-3
    assert 0.1 * u_des.shape[0] < (slack.sum(-1) > 1e-6).sum() < 0.9 * u_des.shape[0]
    assert moved >= 20  # the raw rows' ℓ1 solution is another input on these problems


def test_feasible_agents_keep_the_hard_qp_input():
    """The penalty stays exact: where every row can be met the input is the same."""
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(3, batch=80, num=5, spread=9.0)
    cfg = FilterConfig(mode="worst_case", cost="acceleration")
    old = SafetyFilter(cfg)(states, ext, nbr, nbr_ext, mask, u_des)
    new = SafetyFilter(replace(cfg, **ON))(states, ext, nbr, nbr_ext, mask, u_des)
    feasible = old.slack.sum(-1) <= 1e-9
    assert 10 <= int(feasible.sum()) < 80
    torch.testing.assert_close(new.u[feasible], old.u[feasible], atol=1e-6, rtol=0.0)
    assert (new.slack[feasible] <= 1e-6).all()


def test_infeasible_worst_case_does_not_steer_to_the_box_corner():
    """In the left lane between a car ahead and one overtaking fast from behind, the worst case
    cannot meet its pair rows: the raw rows' ℓ1 input is the box corner (−a_max, ω_max), over
    the left road edge; one slack per neighbour steers less and stays on the road."""
    ego, ext, others, others_ext, mask = highway_overtaken()
    ego[0, 1], ego[0, 3] = 3.7, -0.05
    cfg = FilterConfig(mode="worst_case", cost="acceleration")
    road = two_edges(ego, ext, cfg)
    args = (ego, ext, others, others_ext, mask, torch.tensor([[1.0, 0.0]], dtype=F64), None, road)
    old = SafetyFilter(cfg)(*args)
    new = SafetyFilter(replace(cfg, **ON))(*args)
    assert float(old.slack.sum()) > 1.0 and float(new.slack.sum()) > 1.0  # infeasible
    assert old.u[0].tolist() == pytest.approx([BOX.accel[0], BOX.yaw_rate[1]])
    assert float(old.road_slack[0]) > 0.5
    assert float(new.u[0, 1]) < BOX.yaw_rate[1] - 0.05
    assert float(new.road_slack[0]) == pytest.approx(0.0, abs=1e-9)


def test_unknown_modes_are_refused():
    with pytest.raises(ValueError, match="neighbour_slack"):
        FilterConfig(neighbour_slack=("worst",))
