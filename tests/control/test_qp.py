"""The filter QP: exact fast solver vs the library solvers, brute force, edge cases."""

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from racbf.constraints import InputBounds
from racbf.control.qp import DEFAULT_SLACK_PENALTY, solve_filter_qp

BOX = InputBounds()
LOWER = np.array([BOX.accel[0], BOX.yaw_rate[0]])
UPPER = np.array([BOX.accel[1], BOX.yaw_rate[1]])


def objective(u, u_des, a, b, mask, rho, weights=(1.0, 1.0)):
    """F(u) = ‖u − u_des‖²_W + ρ Σ max(0, −(a·u + b)) over the used rows, numpy ``[B]``."""
    c = np.einsum("bkx,bx->bk", a, u) + b
    quad = (np.asarray(weights) * (u - u_des) ** 2).sum(-1)
    return quad + rho * np.where(mask, np.maximum(-c, 0.0), 0.0).sum(-1)


def random_problems(seed, batch, rows):
    """Rows of mixed scale (1e-3 .. 3), offsets from clearly slack to clearly violated."""
    rng = np.random.default_rng(seed)
    u_des = rng.normal(size=(batch, 2)) * np.array([6.0, 1.0])
    scale = rng.choice([1e-3, 0.01, 0.1, 1.0, 3.0], size=(batch, rows, 1))
    a = rng.normal(size=(batch, rows, 2)) * scale
    b = rng.normal(size=(batch, rows)) * 3.0 * rows**0.5 + 1.5
    mask = rng.random((batch, rows)) < 0.85
    return u_des, a, b, mask


def hard_infeasible(a, b, mask):
    """Whether no u in the box meets every used row (LP: min Σ violation > 0), by HiGHS."""
    out = []
    for ak, bk, mk in zip(a, b, mask, strict=True):
        ak, bk = ak[mk], bk[mk]
        n = len(bk)
        if n == 0:
            out.append(False)
            continue
        res = linprog(
            np.r_[0.0, 0.0, np.ones(n)],
            A_ub=-np.c_[ak, np.eye(n)],
            b_ub=bk,
            bounds=[tuple(BOX.accel), tuple(BOX.yaw_rate)] + [(0, None)] * n,
            method="highs",
        )
        out.append(res.fun > 1e-7)
    return np.array(out)


def solve(u_des, a, b, mask, solver, rho, **kw):
    t = torch.as_tensor
    sol = solve_filter_qp(t(u_des), t(a), t(b), t(mask), slack_penalty=rho, solver=solver, **kw)
    return sol.u.numpy(), sol.converged.numpy(), sol.slack.numpy()


def library_reference(u_des, a, b, mask, rho, fast_u):
    """Clarabel at tolerance 1e-12; where it did not converge or differs from the fast answer
    by > 1e-6, OSQP at 1e-12 too, and the converged answer of lower F is the reference."""
    clar, clar_ok, _ = solve(u_des, a, b, mask, "clarabel", rho, tolerance=1e-12)
    ref, has_ref = clar.copy(), clar_ok.copy()
    check = ~clar_ok | (np.abs(clar - fast_u).max(-1) > 1e-6)
    if check.any():
        idx = np.nonzero(check)[0]
        osqp, osqp_ok, _ = solve(
            u_des[idx], a[idx], b[idx], mask[idx], "osqp", rho, tolerance=1e-12
        )
        f_clar = np.where(
            clar_ok[idx], objective(clar[idx], u_des[idx], a[idx], b[idx], mask[idx], rho), np.inf
        )
        f_osqp = np.where(
            osqp_ok, objective(osqp, u_des[idx], a[idx], b[idx], mask[idx], rho), np.inf
        )
        use_osqp = f_osqp < f_clar
        ref[idx[use_osqp]] = osqp[use_osqp]
        has_ref[idx] = clar_ok[idx] | osqp_ok
    return ref, has_ref


@pytest.fixture(scope="module")
def problem_sets():
    sets = [
        random_problems(seed, size, rows)
        for seed, (size, rows) in enumerate(((1000, 1), (1000, 3), (1000, 8), (300, 24)))
    ]
    return [(*p, hard_infeasible(p[1], p[2], p[3])) for p in sets]


def test_random_sets_hold_feasible_and_infeasible_problems(problem_sets):
    infeasible = np.concatenate([p[4] for p in problem_sets])
    assert 0.2 < infeasible.mean() < 0.8


@pytest.mark.parametrize("rho", [10.0, DEFAULT_SLACK_PENALTY, 1e6])
def test_fast_solver_agrees_with_library_to_1e6(problem_sets, rho):
    for u_des, a, b, mask, infeasible in problem_sets:
        fast, _, slack = solve(u_des, a, b, mask, "fast", rho)
        ref, has_ref = library_reference(u_des, a, b, mask, rho, fast)
        assert has_ref.all()
        assert np.abs(fast - ref).max() <= 1e-6
        f_fast = objective(fast, u_des, a, b, mask, rho)
        f_ref = objective(ref, u_des, a, b, mask, rho)
        # never worse than the library, up to rounding of c_k at the solution (ρ·1e-12)
        assert (f_fast <= f_ref + 1e-9 * (1.0 + np.abs(f_ref)) + rho * 1e-12).all()
        assert (slack[infeasible].sum(-1) > 0).all()  # slack is used exactly when it must be
        assert ((fast >= LOWER) & (fast <= UPPER)).all()


def degenerate_cases():
    """(u_des, rows a, offsets b, expected u or None)."""
    return [
        # u_a ≥ 1 and u_a ≤ −1: both violated in between at constant total 2 -> u = u_des
        ((0.0, 0.2), [(1.0, 0.0), (-1.0, 0.0)], [-1.0, -1.0], (0.0, 0.2)),
        # the same row twice, and a row parallel to a box edge
        ((3.0, 0.5), [(-0.5, -1.0), (-0.5, -1.0)], [0.5, 0.5], None),
        ((0.0, 0.0), [(1.0, 0.0)], [-5.0], (5.0, 0.0)),
        # rows that do not depend on u (constant violation / constant slack)
        ((2.0, 0.1), [(0.0, 0.0), (0.0, 0.0), (-1.0, 0.0)], [-2.0, 1.0, 1.0], (1.0, 0.1)),
        # violated on the whole box: the box edge, with slack
        ((0.0, 0.0), [(1.0, 0.0)], [-20.0], (9.0, 0.0)),
        # three rows through one point, u_des on a line, lines through a box corner
        ((5.0, 0.5), [(-1.0, -1.0), (-1.0, 1.0), (-1.0, 0.0)], [1.0, 1.0, 1.0], None),
        ((1.0, 0.0), [(-1.0, 0.0)], [1.0], (1.0, 0.0)),
        ((12.0, 2.0), [(-1.0, -9.0 / (np.pi / 4))], [18.0], None),
        ((-12.0, -2.0), [(1.0, 1.0), (1.0, -1.0)], [9.0 + np.pi / 4, 9.0 - np.pi / 4], None),
        # nearly antiparallel, nearly infeasible sliver
        ((0.0, 0.0), [(1.0, 1e-3), (-1.0, 1e-3)], [-1.0, 1.0 - 1e-9], None),
    ]


@pytest.mark.parametrize("rho", [10.0, DEFAULT_SLACK_PENALTY])
def test_degenerate_problems(rho):
    for u_des, rows, offsets, expected in degenerate_cases():
        u_des = np.array([u_des])
        a, b = np.array([rows], dtype=float), np.array([offsets], dtype=float)
        mask = np.ones(b.shape, dtype=bool)
        fast, _, _ = solve(u_des, a, b, mask, "fast", rho)
        ref, has_ref = library_reference(u_des, a, b, mask, rho, fast)
        assert has_ref.all()
        np.testing.assert_allclose(fast, ref, atol=1e-6)
        if expected is not None and rho == DEFAULT_SLACK_PENALTY:
            np.testing.assert_allclose(fast[0], expected, atol=1e-12)


@pytest.mark.parametrize("weights", [(1.0, 1.0), (1.0, 50.0)])
def test_feasible_problems_meet_every_row_brute_force(weights):
    """Where a grid over the box finds feasible points, the solution meets every row, uses no
    slack, and is at least as close to u_des as every feasible grid point."""
    rng = np.random.default_rng(7)
    grid = np.stack(
        np.meshgrid(np.linspace(*BOX.accel, 241), np.linspace(*BOX.yaw_rate, 241)), -1
    ).reshape(-1, 2)
    checked = 0
    for rows in (1, 2, 3):
        u_des = rng.normal(size=(100, 2)) * np.array([6.0, 1.0])
        direction = rng.normal(size=(100, rows, 2))
        a = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
        a = a * rng.uniform(0.3, 3.0, size=(100, rows, 1))
        b = rng.normal(size=(100, rows)) * 3.0
        mask = np.ones((100, rows), dtype=bool)
        for solver, tol in (("fast", 1e-9), ("clarabel", 1e-6)):
            u, _, slack = solve(
                u_des, a, b, mask, solver, DEFAULT_SLACK_PENALTY, input_weights=weights
            )
            for k in range(100):
                ok = (grid @ a[k].T + b[k] >= 0).all(-1)
                if not ok.any():
                    continue
                checked += solver == "fast"
                best = (np.asarray(weights) * (grid[ok] - u_des[k]) ** 2).sum(-1).min()
                assert (a[k] @ u[k] + b[k] >= -tol).all()
                assert slack[k].max() <= tol
                assert (np.asarray(weights) * (u[k] - u_des[k]) ** 2).sum() <= best + tol
    assert checked >= 150


def test_masked_rows_are_ignored_even_nan():
    u_des, a, b, _ = random_problems(3, 200, 5)
    keep = np.zeros((200, 5), dtype=bool)
    keep[:, :3] = True
    a_nan, b_nan = a.copy(), b.copy()
    a_nan[:, 3:] = np.nan
    b_nan[:, 4] = np.inf
    for solver in ("fast", "clarabel"):
        masked, _, slack = solve(u_des, a_nan, b_nan, keep, solver, DEFAULT_SLACK_PENALTY)
        trimmed, _, _ = solve(u_des, a[:, :3], b[:, :3], keep[:, :3], solver, DEFAULT_SLACK_PENALTY)
        np.testing.assert_allclose(masked, trimmed, atol=1e-12)
        assert (slack[:, 3:] == 0).all()


def test_no_rows_gives_the_clipped_desired_input():
    u_des = torch.tensor([[3.0, 0.2], [12.0, -2.0]], dtype=torch.float64)
    sol = solve_filter_qp(
        u_des, torch.zeros(2, 0, 2, dtype=torch.float64), torch.zeros(2, 0, dtype=torch.float64)
    )
    assert torch.equal(sol.u, torch.tensor([[3.0, 0.2], [9.0, -np.pi / 4]], dtype=torch.float64))


def test_float32_in_float32_out():
    u_des, a, b, mask = random_problems(4, 10, 3)
    t = torch.as_tensor
    sol = solve_filter_qp(t(u_des).float(), t(a).float(), t(b).float(), t(mask))
    assert sol.u.dtype == torch.float32 and sol.slack.shape == (10, 3)


def test_bad_input_is_refused():
    u, a, b = torch.zeros(2, 2), torch.zeros(2, 3, 2), torch.zeros(2, 3)
    with pytest.raises(ValueError, match="offset"):
        solve_filter_qp(u, a, torch.zeros(2, 4))
    with pytest.raises(ValueError, match="solver"):
        solve_filter_qp(u, a, b, solver="cvxpy")
    with pytest.raises(ValueError, match="slack_penalty"):
        solve_filter_qp(u, a, b, slack_penalty=0.0)
    with pytest.raises(ValueError, match="NaN"):
        solve_filter_qp(u, a, torch.full((2, 3), float("nan")))


def test_one_box_per_problem_matches_each_problem_solved_with_its_own_box():
    """``solve_arrays(box=...)``: B problems with their own boxes in one call give what each
    gives alone with that box as its InputBounds (fast solver and Clarabel alike)."""
    from racbf.control.qp import solve_arrays

    rng = np.random.default_rng(7)
    batch = 12
    u_des = rng.normal(size=(batch, 2)) * [3.0, 0.3]
    lg, off = rng.normal(size=(batch, 4, 2)), rng.normal(size=(batch, 4))
    used = rng.random((batch, 4)) < 0.8
    lg, off = np.where(used[..., None], lg, 0.0), np.where(used, off, 0.0)
    accel = rng.uniform(-9.0, 3.0, batch)
    lower = np.stack((accel, np.full(batch, -0.5)), -1)
    upper = np.stack((accel + rng.uniform(0.0, 4.0, batch), np.full(batch, 0.7)), -1)
    for solver in ("fast", "clarabel"):
        together = solve_arrays(u_des, lg, off, used, solver=solver, box=(lower, upper))[0]
        for b in range(batch):
            box = InputBounds(accel=(lower[b, 0], upper[b, 0]), yaw_rate=(-0.5, 0.7))
            alone = solve_arrays(
                u_des[b : b + 1],
                lg[b : b + 1],
                off[b : b + 1],
                used[b : b + 1],
                bounds=box,
                solver=solver,
            )[0]
            np.testing.assert_array_equal(together[b], alone[0])
        assert ((together >= lower - 1e-12) & (together <= upper + 1e-12)).all()
    with pytest.raises(ValueError, match="lower corner"):
        solve_arrays(u_des, lg, off, used, box=(upper + 1.0, upper))
