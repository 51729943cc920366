"""Exact closed-form solver of the 2-input slack QP of the filter (see :mod:`racbf.control.qp`).

Eliminating the slacks (s_k = max(0, −c_k(u)) at the optimum) leaves, for one agent,

    min_{u ∈ box}  F(u) = ‖u − u_des‖² + ρ Σ_k max(0, −c_k(u)),   c_k(u) = a_k·u + b_k,

a strictly convex piecewise-quadratic function on the plane. Its pieces are the cells of the
arrangement of the lines c_k = 0; on a cell with violated set V it equals ‖u − t_V‖² + const with
t_V = u_des + (ρ/2) Σ_{k∈V} a_k. The unique minimiser u* therefore lies

* inside a cell (and inside the box): u* = t_V for that cell's V;
* on a line (a constraint line or a box edge), inside one of the segments into which the other
  lines cut it: u* minimises the one-dimensional quadratic of that segment, clipped to it
  (this includes the vertices of the arrangement and the box corners).

Every cell touches some segment, so the candidate set {clip(t_V)} ∪ {segment minimisers} over all
segments and the two cells beside each contains u*; all candidates lie in the box, so u* is the
candidate of least F. Constraints that hold (or fail) on the whole box are removed first (or folded
into the target), so only lines crossing the box are enumerated: O(L²·K) work for K crossing
constraints and L = K + 4 lines, batched over agents with numpy in float64.
"""

from __future__ import annotations

import numpy as np

# relative tolerance below which a constraint counts as lying on a segment's line
_ON_LINE_RTOL = 1e-10
# bounds the [chunk, candidates, constraints] work arrays
_MAX_CHUNK_ELEMENTS = 2_000_000


def solve_batch(u_des: np.ndarray, a: np.ndarray, b: np.ndarray, mask: np.ndarray,
                lower: np.ndarray, upper: np.ndarray, rho: float) -> np.ndarray:
    """Minimise F (module docstring) over the box for each of B problems.

    Args:
        u_des: ``[B, 2]``; a: ``[B, N, 2]`` (L_{g_i}h rows); b: ``[B, N]`` offsets; mask:
            ``[B, N]`` bool (False rows are ignored); lower, upper: ``[2]`` box; rho: ρ > 0.
    Returns:
        u* ``[B, 2]`` (float64).
    """
    lo_term = np.minimum(a * lower, a * upper).sum(-1)
    hi_term = np.maximum(a * lower, a * upper).sum(-1)
    always_violated = mask & (b + hi_term <= 0.0)
    crossing = mask & (b + lo_term < 0.0) & (b + hi_term > 0.0)
    target = u_des + 0.5 * rho * (a * always_violated[..., None]).sum(1)
    num_crossing = crossing.sum(1)
    width = int(num_crossing.max(initial=0))
    if width == 0:
        return np.clip(target, lower, upper)
    order = np.argsort(~crossing, axis=1, kind="stable")[:, :width]
    a_c = np.take_along_axis(a, order[..., None], axis=1)
    b_c = np.take_along_axis(b, order, axis=1)
    valid = np.take_along_axis(crossing, order, axis=1)
    a_c = np.where(valid[..., None], a_c, 0.0)
    b_c = np.where(valid, b_c, 1.0)  # padding: c ≡ 1 > 0, never violated
    out = np.empty_like(target)
    num_lines = width + 4
    per_problem = (1 + 3 * num_lines * (width + 1)) * width
    chunk = max(1, _MAX_CHUNK_ELEMENTS // per_problem)
    for start in range(0, target.shape[0], chunk):
        sl = slice(start, start + chunk)
        out[sl] = _solve_crossing(target[sl], a_c[sl], b_c[sl], valid[sl], lower, upper, rho)
    return out


def _lines(a: np.ndarray, b: np.ndarray, valid: np.ndarray, lower: np.ndarray,
           upper: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Constraint lines then the 4 box edges as p0 + τ d with τ ∈ [τ_lo, τ_hi] inside the box.

    Returns p0 ``[B, L, 2]``, unit d ``[B, L, 2]``, τ_lo and τ_hi ``[B, L]`` (L = K + 4).
    """
    batch = a.shape[0]
    norm_sq = np.where(valid, (a * a).sum(-1), 1.0)
    p0 = np.where(valid[..., None], -(b / norm_sq)[..., None] * a, lower)
    d = np.stack((-a[..., 1], a[..., 0]), -1) / np.sqrt(norm_sq)[..., None]
    d = np.where(valid[..., None], d, np.array([1.0, 0.0]))
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lower - p0) / d, (upper - p0) / d
    inside = (p0 >= lower) & (p0 <= upper)
    enter = np.where(d != 0.0, np.minimum(t1, t2), np.where(inside, -np.inf, np.inf))
    leave = np.where(d != 0.0, np.maximum(t1, t2), np.where(inside, np.inf, -np.inf))
    tau_lo = np.where(valid, enter.max(-1), 0.0)
    tau_hi = np.where(valid, np.maximum(leave.min(-1), tau_lo), 0.0)
    (la, lw), (ua, uw) = lower, upper
    edge_p0 = np.array([[la, lw], [ua, lw], [la, lw], [la, uw]])
    edge_d = np.array([[0.0, 1.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0]])
    edge_len = np.array([uw - lw, uw - lw, ua - la, ua - la])
    p0 = np.concatenate((p0, np.broadcast_to(edge_p0, (batch, 4, 2))), 1)
    d = np.concatenate((d, np.broadcast_to(edge_d, (batch, 4, 2))), 1)
    tau_lo = np.concatenate((tau_lo, np.zeros((batch, 4))), 1)
    tau_hi = np.concatenate((tau_hi, np.broadcast_to(edge_len, (batch, 4))), 1)
    return p0, d, tau_lo, tau_hi


def _segments(p0: np.ndarray, d: np.ndarray, tau_lo: np.ndarray, tau_hi: np.ndarray,
              a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cut every line at its crossings with the constraint lines: segment ends ``[B, L, K+1]``."""
    rate = np.einsum("blx,bkx->blk", d, a)  # dc_k/dτ along line l
    at_p0 = np.einsum("blx,bkx->blk", p0, a) + b[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.where(rate != 0.0, -at_p0 / rate, tau_lo[..., None])
    cross = np.clip(np.nan_to_num(cross, nan=0.0), tau_lo[..., None], tau_hi[..., None])
    breaks = np.sort(np.concatenate((tau_lo[..., None], cross, tau_hi[..., None]), -1), -1)
    return breaks[..., :-1], breaks[..., 1:]


def _candidates(target: np.ndarray, a: np.ndarray, b: np.ndarray, valid: np.ndarray,
                lower: np.ndarray, upper: np.ndarray, rho: float) -> np.ndarray:
    """All candidate points of the module docstring, ``[B, C, 2]``, each inside the box."""
    p0, d, tau_lo, tau_hi = _lines(a, b, valid, lower, upper)
    start, end = _segments(p0, d, tau_lo, tau_hi, a, b)
    mid = p0[:, :, None, :] + (0.5 * (start + end))[..., None] * d[:, :, None, :]
    c_mid = np.einsum("blsx,bkx->blsk", mid, a) + b[:, None, None, :]
    scale = np.abs(upper).max() + np.abs(lower).max()
    tol = _ON_LINE_RTOL * (np.abs(a).sum(-1) * scale + np.abs(b))[:, None, None, :]
    strict = valid[:, None, None, :] & (c_mid < -tol)
    on_line = valid[:, None, None, :] & (np.abs(c_mid) <= tol)
    pull_out = 0.5 * rho * np.einsum("blsk,bkx->blsx", strict.astype(float), a)
    pull_on = 0.5 * rho * np.einsum("blsk,bkx->blsx", on_line.astype(float), a)
    # minimiser of the segment's quadratic |u − t_V|² along the line, clipped to the segment
    shift = target[:, None, None, :] + pull_out - p0[:, :, None, :]
    tau = np.clip((shift * d[:, :, None, :]).sum(-1), start, end)
    on_segment = p0[:, :, None, :] + tau[..., None] * d[:, :, None, :]
    beside = target[:, None, None, :] + pull_out
    batch = target.shape[0]
    points = np.concatenate((
        target[:, None, :],
        on_segment.reshape(batch, -1, 2),
        beside.reshape(batch, -1, 2),
        (beside + pull_on).reshape(batch, -1, 2)), 1)
    return np.clip(points, lower, upper)


def _solve_crossing(target: np.ndarray, a: np.ndarray, b: np.ndarray, valid: np.ndarray,
                    lower: np.ndarray, upper: np.ndarray, rho: float) -> np.ndarray:
    """Pick the least-F candidate; a second pass compares F differences to a first pick u0.

    F reaches ρ·violation ≫ 1 on infeasible problems, so plain F values lose the digits that
    separate near-tied candidates; differences are formed from a_k·(u − u0) instead.
    """
    points = _candidates(target, a, b, valid, lower, upper, rho)
    c = np.einsum("bcx,bkx->bck", points, a) + b[:, None, :]
    objective = ((points - target[:, None, :]) ** 2).sum(-1) + rho * np.maximum(-c, 0.0).sum(-1)
    first = np.argmin(objective, axis=1)
    rows = np.arange(points.shape[0])
    u0, c0 = points[rows, first], c[rows, first][:, None, :]
    step = points - u0[:, None, :]
    dc = np.einsum("bcx,bkx->bck", step, a)
    both = (c0 < 0.0) & (c < 0.0)
    d_pen = np.where(both, -dc, np.maximum(-c, 0.0) - np.maximum(-c0, 0.0)).sum(-1)
    d_quad = (step * (points + u0[:, None, :] - 2.0 * target[:, None, :])).sum(-1)
    best = np.argmin(d_quad + rho * d_pen, axis=1)
    return points[rows, best]
