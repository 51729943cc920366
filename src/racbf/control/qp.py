"""The filter's QP (eq. 9 with Q_i = ‖u_i − u_des‖²) with slack, and its solvers.

For one agent with constraint rows ``a_k · u + b_k ≥ 0`` (one per neighbour k):

    min_{u, s}  ‖u − u_des‖²_W + ρ Σ_k s_k          (‖v‖²_W = w_a v_a² + w_ω v_ω², W = I default)
    s.t.        a_k · u + b_k + s_k ≥ 0,   s_k ≥ 0,   u ∈ 𝒰 (box).

Why an ℓ1 (linear) slack penalty: it is an *exact* penalty — whenever the hard QP (s = 0) is
feasible and ρ exceeds its Lagrange multipliers, the solution is the hard QP's and the slack is
exactly 0, so a feasible filter never trades safety for comfort; a quadratic penalty ρ‖s‖² would
leave a violation λ/2ρ on every active constraint. When the hard QP is infeasible the ℓ1 term
minimises the total violation first (for large ρ). No extra quadratic term is needed for
uniqueness: the objective is strictly convex in u, and for the optimal u each s_k is forced to
max(0, −c_k(u)). The slack reported is that value, recomputed from u for every solver.
ρ = 1e4 by default: a multiplier is about 2‖u − u_des‖/‖a_k‖ ≤ 40/‖a_k‖ on the default box, so
the penalty is exact for rows with ‖L_{g_i}h‖ above ~4e-3 (flatter rows are left to slack).

A diagonal W (one for all agents, or one per agent ``[B, 2]``, e.g. the acceleration cost of
:mod:`racbf.control.filter` whose yaw-rate weight grows with v²) is handled by the change of
variables u' = W^½ u (box and rows scale, constraint values and slacks are unchanged), so every
solver sees the isotropic problem.

Solvers: ``"clarabel"`` (interior point) and ``"osqp"`` (ADMM) through their own Python APIs, one
problem at a time; ``"fast"``, the exact enumeration of :mod:`racbf.control.fast_qp`, batched
(it agrees to 1e-6 with Clarabel at tolerance 1e-12, or with OSQP where Clarabel falls short of
that, on thousands of random problems, see tests/control/test_qp.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from racbf.arrays import like, numpy64, numpy_bool
from racbf.constraints import InputBounds
from racbf.control import fast_qp
from racbf.finite import any_fault

if TYPE_CHECKING:
    import torch

SOLVERS = ("fast", "clarabel", "osqp")
DEFAULT_SLACK_PENALTY = 1e4
_DEFAULT_BOUNDS = InputBounds()


@dataclass(frozen=True)
class QPSolution:
    """Filter QP results for B agents with N constraint rows each.

    Attributes:
        u: ``[B, 2]`` filtered input (a numpy array, or a tensor of ``u_des``'s dtype and device
            when ``u_des`` is one).
        slack: ``[B, N]`` s_k = max(0, −(a_k·u + b_k)); 0 where the mask is False.
        converged: ``[B]`` bool, the library's "solved" status (always True for ``"fast"``).
        solver: the solver's name.
    """

    u: np.ndarray | torch.Tensor
    slack: np.ndarray | torch.Tensor
    converged: np.ndarray | torch.Tensor
    solver: str


def solve_filter_qp(
    u_des: np.ndarray | torch.Tensor,
    lg: np.ndarray | torch.Tensor,
    offset: np.ndarray | torch.Tensor,
    mask: np.ndarray | torch.Tensor | None = None,
    *,
    bounds: InputBounds = _DEFAULT_BOUNDS,
    slack_penalty: float = DEFAULT_SLACK_PENALTY,
    solver: str = "fast",
    input_weights: tuple[float, float] | np.ndarray = (1.0, 1.0),
    tolerance: float = 1e-8,
) -> QPSolution:
    """Solve the slack QP of the module docstring for B agents at once.

    Args (numpy arrays or torch tensors; the solution comes in ``u_des``'s kind):
        u_des: ``[B, 2]`` desired inputs (a, ω).
        lg: ``[B, N, 2]`` rows a_k (L_{g_i}h for neighbour k).
        offset: ``[B, N]`` constant parts b_k (e.g. :func:`racbf.constraints.ra_cbf_offset`).
        mask: ``[B, N]`` bool, False for padding rows (their values are ignored, NaN allowed);
            None = all rows used.
        bounds: the input box 𝒰.  slack_penalty: ρ > 0.  solver: one of :data:`SOLVERS`.
        input_weights: (w_a, w_ω) > 0 of the weighted norm ‖u − u_des‖²_W, ``[2]`` or one pair
            per agent ``[B, 2]``.
        tolerance: gap/feasibility tolerance handed to the library solvers.
    Returns:
        :class:`QPSolution`.
    Raises:
        ValueError: bad shapes, NaN/inf in used rows, unknown solver, ρ ≤ 0 or W ≤ 0.
    """
    u_np, a_np, b_np, m_np = _as_numpy(u_des, lg, offset, mask)
    u, slack, ok = solve_arrays(
        u_np,
        a_np,
        b_np,
        m_np,
        bounds=bounds,
        slack_penalty=slack_penalty,
        solver=solver,
        input_weights=input_weights,
        tolerance=tolerance,
    )
    return QPSolution(
        u=like(u, u_des), slack=like(slack, u_des), converged=like(ok, u_des), solver=solver
    )


def solve_arrays(
    u_des: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    mask: np.ndarray,
    *,
    bounds: InputBounds = _DEFAULT_BOUNDS,
    slack_penalty: float = DEFAULT_SLACK_PENALTY,
    solver: str = "fast",
    input_weights: tuple[float, float] | np.ndarray = (1.0, 1.0),
    tolerance: float = 1e-8,
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`solve_filter_qp` on float64 arrays whose padding rows are zeros (no torch, for
    the filter's per-step call): (u ``[B, 2]``, slack ``[B, N]``, solved ``[B]``). ``box``
    (lower, upper ``[B, 2]``), when given, is one input box per problem instead of ``bounds``."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
    if not slack_penalty > 0:
        raise ValueError(f"slack_penalty must be > 0, got {slack_penalty}")
    root_w = np.sqrt(np.asarray(input_weights, dtype=np.float64))
    if root_w.shape not in ((2,), (u_des.shape[0], 2)) or any_fault((), (root_w,)):
        raise ValueError(f"input_weights must be two numbers > 0 (or [B, 2]), got {input_weights}")
    if box is None:
        lower = np.array((bounds.accel[0], bounds.yaw_rate[0]), dtype=np.float64)
        upper = np.array((bounds.accel[1], bounds.yaw_rate[1]), dtype=np.float64)
    else:
        lower, upper = (np.broadcast_to(np.asarray(x, np.float64), u_des.shape) for x in box)
        if not (lower <= upper).all():
            raise ValueError("box: every lower corner must be <= its upper corner")
    if solver == "fast":  # scaling, solve, clip and slack in one compiled pass
        u, slack = fast_qp.solve_weighted(u_des, a, b, mask, lower, upper, root_w, slack_penalty)
        return u, slack, np.ones(u.shape[0], dtype=bool)
    root_w = np.broadcast_to(root_w, u_des.shape)
    u_scaled, ok = _solve_scaled(
        u_des * root_w,
        a / root_w[:, None, :],
        b,
        mask,
        lower * root_w,
        upper * root_w,
        slack_penalty,
        solver,
        tolerance,
    )
    u = np.clip(u_scaled / root_w, lower, upper)  # undo the scaling; clip its rounding
    slack = np.where(mask, np.maximum(-(np.einsum("bkx,bx->bk", a, u) + b), 0.0), 0.0)
    return u, slack, ok


def neighbour_rows(
    a: np.ndarray,
    b: np.ndarray,
    mask: np.ndarray,
    groups: np.ndarray,
    input_weights: tuple[float, float] | np.ndarray = (1.0, 1.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Rows rescaled so the ℓ1 slack penalty counts each group's violation distance once.

    Each row a_k·u + b_k ≥ 0 is divided by ‖a_k‖_{W⁻¹} = ‖W^-½ a_k‖, so its value is the signed
    distance of u from the row's line in the cost's metric (‖v‖_W, m/s² for the acceleration
    cost), and by n_g, the number of used rows of its group g (one neighbour's pair, kink and
    chord rows): the penalty is then ρ Σ_g (mean over g's rows of the violation distance), a
    neighbour counting once whatever its number of rows and its gradient's size. For one violated
    row per group (or coinciding rows) that is the QP with one slack per group,
    s_g ≥ −(a_k·u + b_k)/‖a_k‖_{W⁻¹} for every k ∈ g. Rows with a zero gradient keep their scale.

    Args:
        a: ``[B, N, 2]`` rows; b: ``[B, N]`` offsets; mask: ``[B, N]`` used rows; groups:
            ``[N]`` or ``[B, N]`` int ≥ 0, the group of each row (e.g. its neighbour slot);
            input_weights: (w_a, w_ω) of the cost, ``[2]`` or ``[B, 2]``.
    Returns:
        the rescaled (a ``[B, N, 2]``, b ``[B, N]``), same constraint set.
    """
    root_w = np.broadcast_to(np.sqrt(np.asarray(input_weights, dtype=np.float64)), (a.shape[0], 2))
    norm = np.linalg.norm(a / root_w[:, None, :], axis=-1)
    norm = np.where(norm > 0.0, norm, 1.0)
    groups = np.broadcast_to(np.asarray(groups, dtype=np.int64), mask.shape)
    span = int(groups.max(initial=0)) + 1
    ids = groups + span * np.arange(mask.shape[0])[:, None]  # one id per agent and group
    count = np.maximum(np.bincount(ids.ravel(), mask.ravel(), span * mask.shape[0])[ids], 1)
    scale = 1.0 / (norm * count)
    return a * scale[..., None], b * scale


def _solve_scaled(
    u_des: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    mask: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    rho: float,
    solver: str,
    tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The isotropic problem (W = I) with an interior-point solver (Clarabel or OSQP; the fast
    solver runs in :func:`racbf.control.fast_qp.solve_weighted`): u ``[B, 2]``, solved ``[B]``."""
    solve_one = _solve_clarabel if solver == "clarabel" else _solve_osqp
    results = [
        solve_one(u_des[k], a[k][mask[k]], b[k][mask[k]], lower[k], upper[k], rho, tol)
        for k in range(u_des.shape[0])
    ]
    u = np.array([r[0] for r in results]).reshape(-1, 2)
    return u, np.array([r[1] for r in results], dtype=bool)


def _as_numpy(u_des: Any, lg: Any, offset: Any, mask: Any) -> tuple[np.ndarray, ...]:
    """Validate shapes, zero the padding rows, convert to float64 numpy."""
    if u_des.ndim != 2 or u_des.shape[-1] != 2:
        raise ValueError(f"u_des must be [B, 2], got {tuple(u_des.shape)}")
    batch = u_des.shape[0]
    if lg.ndim != 3 or lg.shape[0] != batch or lg.shape[-1] != 2:
        raise ValueError(f"lg must be [B, N, 2] with B = {batch}, got {tuple(lg.shape)}")
    rows = lg.shape[1]
    if tuple(offset.shape) != (batch, rows):
        raise ValueError(f"offset must be [B, N] = {(batch, rows)}, got {tuple(offset.shape)}")
    m_np = np.ones((batch, rows), dtype=bool) if mask is None else numpy_bool(mask)
    if m_np.shape != (batch, rows) or m_np.dtype != np.bool_:
        raise ValueError(f"mask must be a bool [B, N] = {(batch, rows)} array")
    a_np = np.where(m_np[..., None], numpy64(lg), 0.0)
    b_np = np.where(m_np, numpy64(offset), 0.0)
    u_np = numpy64(u_des)
    if not (np.isfinite(a_np).all() and np.isfinite(b_np).all() and np.isfinite(u_np).all()):
        raise ValueError("u_des, lg or offset contains NaN or inf in an unmasked row")
    return u_np, a_np, b_np, m_np


def _qp_matrices(
    u_des: np.ndarray, a: np.ndarray, b: np.ndarray, rho: float
) -> tuple[Any, np.ndarray, np.ndarray]:
    """x = [u, s]: P (upper triangle), q, and the rows [a_k, e_k] of a_k·u + s_k (n = len(b))."""
    n = b.shape[0]
    import scipy.sparse as sp  # only the library solvers need scipy (the [qp] extra)

    p = sp.csc_matrix(
        (np.array([2.0, 2.0]), (np.array([0, 1]), np.array([0, 1]))), shape=(n + 2, n + 2)
    )
    q = np.concatenate((-2.0 * u_des, np.full(n, rho)))
    rows = np.concatenate((a, np.eye(n)), 1)
    return p, q, rows


def _solve_clarabel(
    u_des: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    rho: float,
    tol: float,
) -> tuple[np.ndarray, bool]:
    """One problem with Clarabel (A x + z = h, z ≥ 0)."""
    import clarabel

    n = b.shape[0]
    p, q, rows = _qp_matrices(u_des, a, b, rho)
    eye_u = np.concatenate((np.eye(2), np.zeros((2, n))), 1)
    slack_only = np.concatenate((np.zeros((n, 2)), np.eye(n)), 1)
    import scipy.sparse as sp

    a_mat = sp.csc_matrix(np.concatenate((-rows, -slack_only, eye_u, -eye_u), 0))
    h = np.concatenate((b, np.zeros(n), upper, -lower))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    settings.tol_ktratio = min(settings.tol_ktratio, tol)
    settings.max_iter = 200
    # the ρ-sized linear costs of the slacks upset Clarabel's equilibration: with it, simple
    # problems end in MaxIterations (tests/control/test_qp.py has examples); without, all solve
    settings.equilibrate_enable = False
    result = clarabel.DefaultSolver(
        p, q, a_mat, h, [clarabel.NonnegativeConeT(h.shape[0])], settings
    ).solve()
    return np.asarray(result.x[:2]), str(result.status) == "Solved"


def _solve_osqp(
    u_des: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    rho: float,
    tol: float,
) -> tuple[np.ndarray, bool]:
    """One problem with OSQP (l ≤ A x ≤ u); no polishing (it prints to stdout)."""
    import osqp

    n = b.shape[0]
    p, q, rows = _qp_matrices(u_des, a, b, rho)
    slack_only = np.concatenate((np.zeros((n, 2)), np.eye(n)), 1)
    eye_u = np.concatenate((np.eye(2), np.zeros((2, n))), 1)
    import scipy.sparse as sp

    a_mat = sp.csc_matrix(np.concatenate((rows, slack_only, eye_u), 0))
    low = np.concatenate((-b, np.zeros(n), lower))
    high = np.concatenate((np.full(2 * n, np.inf), upper))
    model = osqp.OSQP()
    model.setup(
        p,
        q,
        a_mat,
        low,
        high,
        verbose=False,
        eps_abs=tol,
        eps_rel=tol,
        polishing=False,
        max_iter=100_000,
    )
    result = model.solve(raise_error=False)  # the status is reported instead
    return np.asarray(result.x[:2]), result.info.status == "solved"
