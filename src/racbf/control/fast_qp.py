"""Exact solver of the 2-input slack QP of the filter (see :mod:`racbf.control.qp`), compiled.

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
candidate of least F. Rows that hold (or fail) on the whole box are dropped first (or folded into
the target t), so only the K lines crossing the box are walked: O(K² log K) work per agent (plus
O(K) per cell candidate inside the box, rare for large ρ), a loop over agents compiled with
numba, float64 throughout (no fast-math: exactness matters here). The line walks and the lines
are inlined into the candidates' loop: a call per line cost about a tenth of the solve.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

# relative tolerance below which a row counts as lying on a segment's line (parallel duplicates)
_ON_LINE_RTOL = 1e-10


class _Scratch(NamedTuple):
    """Work arrays of one agent's solve, allocated once per batch for N rows: t [2], keep [N],
    a [N, 2], b [N], lines [N + 4, 6], tol [N], points [C_max, 2], cross, rows, order [N],
    values [N] (the rows at the first pick of :func:`_least_objective`)."""

    t: np.ndarray
    keep: np.ndarray
    a: np.ndarray
    b: np.ndarray
    lines: np.ndarray
    tol: np.ndarray
    points: np.ndarray
    cross: np.ndarray
    rows: np.ndarray
    order: np.ndarray
    values: np.ndarray


def solve_batch(
    u_des: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    mask: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    rho: float,
) -> np.ndarray:
    """Minimise F (module docstring) over the box for each of B problems.

    Args:
        u_des: ``[B, 2]``; a: ``[B, N, 2]`` (L_{g_i}h rows); b: ``[B, N]`` offsets; mask:
            ``[B, N]`` bool (False rows are ignored); lower, upper: ``[2]`` box, or ``[B, 2]``
            one box per problem; rho: ρ > 0.
    Returns:
        u* ``[B, 2]`` (float64).
    """
    return solve_weighted(u_des, a, b, mask, lower, upper, np.ones(2), rho)[0]


def solve_weighted(
    u_des: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    mask: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    root_w: np.ndarray,
    rho: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The QP min ‖W^½ (u − u_des)‖² + ρ Σ max(0, −(a·u + b)) over the box, W = diag(w):
    :func:`solve_batch` of the problem scaled to W = I (u' = W^½ u), its answer scaled back and
    clipped to the box (its rounding), and the rows' violations there.

    Args: as :func:`solve_batch`; root_w: ``[2]`` or ``[B, 2]`` the √w (> 0).
    Returns: u ``[B, 2]`` and slack ``[B, N]`` (max(0, −(a·u + b)) at used rows, else 0).
    """
    shape = u_des.shape
    u, slack = np.empty(shape), np.empty(mask.shape)
    solve = _solve_all_threaded if shape[0] >= 2 * CHUNK else _solve_all
    solve(
        _c64(u_des),
        _c64(a),
        _c64(b),
        np.ascontiguousarray(mask, np.bool_),
        # copies: a broadcast view of one row is read-only, another type to numba (and a
        # second compilation of every function below)
        _rows_of(lower, shape),
        _rows_of(upper, shape),
        _rows_of(root_w, shape),
        float(rho),
        u,
        slack,
    )
    return u, slack


def _c64(x: np.ndarray) -> np.ndarray:
    """``x`` as C-contiguous float64 (itself when it is)."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(x, np.float64)


def _rows_of(x: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``x`` (``[2]`` or ``[B, 2]``) as a new C-contiguous float64 ``[B, 2]``."""
    out = np.empty(shape)
    out[...] = x
    return out


# no fast-math: u_des·√w, a/√w, the box·√w, then u'/√w clipped, each rounded as numpy rounds
# the same elementwise operations
@numba.njit(cache=True)
def _solve_range(u_des, a, b, mask, lower, upper, root_w, rho, u, slack, first, stop):
    """Problems ``first`` to ``stop − 1``, one after another, with scratch of their own."""
    rows = a.shape[1]
    # scratch for one agent at a time, sized for all N rows crossing the box
    lines = np.empty((rows + 4, 6))
    points = np.empty((1 + lines.shape[0] * (1 + 2 * (rows + 1)), 2))
    scratch = _Scratch(
        np.empty(2),
        np.empty(rows, np.int64),
        np.empty((rows, 2)),
        np.empty(rows),
        lines,
        np.empty(rows),
        points,
        np.empty(rows),
        np.empty(rows, np.int64),
        np.empty(rows, np.int64),
        np.empty(rows),
    )
    scaled_a = np.empty((rows, 2))
    target, low, high, out = np.empty(2), np.empty(2), np.empty(2), np.empty(2)
    for p in range(first, stop):
        w = root_w[p]
        for c in range(2):
            target[c] = u_des[p, c] * w[c]
            low[c], high[c] = lower[p, c] * w[c], upper[p, c] * w[c]
        for k in range(rows):
            scaled_a[k, 0], scaled_a[k, 1] = a[p, k, 0] / w[0], a[p, k, 1] / w[1]
        _solve_one(target, scaled_a, b[p], mask[p], low, high, rho, out, scratch)
        for c in range(2):
            u[p, c] = min(max(out[c] / w[c], lower[p, c]), upper[p, c])
        for k in range(rows):
            value = a[p, k, 0] * u[p, 0] + a[p, k, 1] * u[p, 1] + b[p, k]
            slack[p, k] = max(-value, 0.0) if mask[p, k] else 0.0


@numba.njit(cache=True)
def _solve_all(u_des, a, b, mask, lower, upper, root_w, rho, u, slack):
    _solve_range(u_des, a, b, mask, lower, upper, root_w, rho, u, slack, 0, u_des.shape[0])


#: problems per unit of threaded work; batches of at least two units run on numba's threads
#: (each problem is solved alone, so the answers do not depend on the threads)
CHUNK = 64


@numba.njit(cache=True, parallel=True)
def _solve_all_threaded(u_des, a, b, mask, lower, upper, root_w, rho, u, slack):
    count = u_des.shape[0]
    for chunk in numba.prange((count + CHUNK - 1) // CHUNK):
        first = chunk * CHUNK
        stop = min(count, first + CHUNK)
        _solve_range(u_des, a, b, mask, lower, upper, root_w, rho, u, slack, first, stop)


@numba.njit(cache=True)
def _solve_one(u_des, a, b, mask, lower, upper, rho, out, scratch):
    """One agent: fold/drop the rows, enumerate the candidates, keep the least F."""
    t = scratch.t
    t[0], t[1] = u_des[0], u_des[1]
    keep = scratch.keep
    num = 0
    for k in range(a.shape[0]):
        if not mask[k]:
            continue
        low = (
            b[k]
            + min(a[k, 0] * lower[0], a[k, 0] * upper[0])
            + min(a[k, 1] * lower[1], a[k, 1] * upper[1])
        )
        high = (
            b[k]
            + max(a[k, 0] * lower[0], a[k, 0] * upper[0])
            + max(a[k, 1] * lower[1], a[k, 1] * upper[1])
        )
        if high <= 0.0:  # violated on the whole box: a constant pull on the target
            t[0] += 0.5 * rho * a[k, 0]
            t[1] += 0.5 * rho * a[k, 1]
        elif low < 0.0:
            keep[num] = k
            num += 1
    if num == 0:
        out[0] = min(max(t[0], lower[0]), upper[0])
        out[1] = min(max(t[1], lower[1]), upper[1])
        return
    ac, bc = scratch.a[:num], scratch.b[:num]
    for i in range(num):
        ac[i, 0], ac[i, 1], bc[i] = a[keep[i], 0], a[keep[i], 1], b[keep[i]]
    count = _candidates(t, ac, bc, lower, upper, rho, scratch)
    best = _least_objective(scratch.points[:count], t, ac, bc, rho, scratch.values)
    points = scratch.points
    out[0] = points[best, 0]
    out[1] = points[best, 1]


@numba.njit(cache=True, inline="always")
def _lines(a, b, lower, upper, lines):
    """Crossing-row lines then the 4 box edges as p0 + τ d, τ ∈ [lo, hi], into ``lines[:L]``
    (``[L, 6]``, L = rows + 4)."""
    num = a.shape[0]
    for k in range(num):
        norm_sq = a[k, 0] ** 2 + a[k, 1] ** 2
        norm = np.sqrt(norm_sq)
        p0x, p0y = -b[k] * a[k, 0] / norm_sq, -b[k] * a[k, 1] / norm_sq
        dx, dy = -a[k, 1] / norm, a[k, 0] / norm
        enter, leave = -np.inf, np.inf
        for p, d, lo, hi in ((p0x, dx, lower[0], upper[0]), (p0y, dy, lower[1], upper[1])):
            if d != 0.0:
                t1, t2 = (lo - p) / d, (hi - p) / d
                enter, leave = max(enter, min(t1, t2)), min(leave, max(t1, t2))
        _put(lines[k], p0x, p0y, dx, dy, enter, max(enter, leave))
    (la, lw), (ua, uw) = (lower[0], lower[1]), (upper[0], upper[1])
    _put(lines[num], la, lw, 0.0, 1.0, 0.0, uw - lw)
    _put(lines[num + 1], ua, lw, 0.0, 1.0, 0.0, uw - lw)
    _put(lines[num + 2], la, lw, 1.0, 0.0, 0.0, ua - la)
    _put(lines[num + 3], la, uw, 1.0, 0.0, 0.0, ua - la)


@numba.njit(cache=True, inline="always")
def _put(row, p0x, p0y, dx, dy, lo, hi):
    row[0], row[1], row[2], row[3], row[4], row[5] = p0x, p0y, dx, dy, lo, hi


@numba.njit(cache=True)
def _candidates(t, a, b, lower, upper, rho, scratch):
    """The number C of candidate points, put in ``scratch.points[:C]``: clip(t), each line's
    exact minimiser and the t_V of the cells beside every segment that lie strictly inside the
    box (a clipped t_V is a boundary point, never better than the box edges' own minimisers)."""
    num = a.shape[0]
    lines = scratch.lines[: num + 4]
    _lines(a, b, lower, upper, lines)
    scale = max(abs(lower[0]), abs(upper[0])) + max(abs(lower[1]), abs(upper[1]))
    tol = scratch.tol
    for k in range(num):
        tol[k] = _ON_LINE_RTOL * ((abs(a[k, 0]) + abs(a[k, 1])) * scale + abs(b[k]))
    points = scratch.points
    points[0, 0] = min(max(t[0], lower[0]), upper[0])
    points[0, 1] = min(max(t[1], lower[1]), upper[1])
    count = np.int64(1)  # not the literal 1: _walk_line would be compiled for both types
    cross, rows, order = scratch.cross, scratch.rows, scratch.order
    for line in range(lines.shape[0]):
        count = _walk_line(
            lines[line],
            line if line < num else -1,
            t,
            a,
            b,
            tol,
            lower,
            upper,
            rho,
            points,
            count,
            cross,
            rows,
            order,
        )
    return count


@numba.njit(cache=True, inline="always")
def _walk_line(line, own, t, a, b, tol, lower, upper, rho, points, count, cross, rows, order):
    """Walk one line through its crossings with the rows, keeping F's violated set V.

    Along the line F = (τ − τ_t)² + ρ Σ_V (−c_k) + const and every crossing drops the slope sum
    G = Σ_V a_k·d by |a_k·d|, so the exact 1-D minimiser is the first segment's clipped
    stationary point that does not pass the segment's end. Rows lying on the line (its own row,
    duplicates) are kept apart, and both cells beside each segment are offered.
    """
    p0x, p0y, dx, dy, lo, hi = line[0], line[1], line[2], line[3], line[4], line[5]
    slope = sx = sy = on_x = on_y = 0.0
    found = 0
    for k in range(a.shape[0]):
        rate = a[k, 0] * dx + a[k, 1] * dy
        c_lo = a[k, 0] * (p0x + lo * dx) + a[k, 1] * (p0y + lo * dy) + b[k]
        if k == own or (abs(c_lo) <= tol[k] and abs(c_lo + rate * (hi - lo)) <= tol[k]):
            on_x, on_y = on_x + a[k, 0], on_y + a[k, 1]
            continue
        at = lo - c_lo / rate if rate != 0.0 else (np.inf if c_lo < 0.0 else -np.inf)
        if (rate >= 0.0 and at > lo) or (rate < 0.0 and at <= lo):  # violated just after lo
            slope, sx, sy = slope + rate, sx + a[k, 0], sy + a[k, 1]
        if lo < at < hi:
            cross[found], rows[found] = at, k
            found += 1
    if found > _SMALL_SORT:
        order = np.argsort(cross[:found])
    else:
        _insertion_argsort(cross, found, order)
    tau_t = (t[0] - p0x) * dx + (t[1] - p0y) * dy
    start, done = lo, False
    for i in range(found + 1):
        end = cross[order[i]] if i < found else hi
        for inc in (0.0, 1.0):
            cx = t[0] + 0.5 * rho * (sx + inc * on_x)
            cy = t[1] + 0.5 * rho * (sy + inc * on_y)
            if lower[0] < cx < upper[0] and lower[1] < cy < upper[1]:
                points[count, 0], points[count, 1] = cx, cy
                count += 1
        stationary = tau_t + 0.5 * rho * slope
        if not done and (stationary <= end or i == found):
            tau = min(max(stationary, start), end)
            points[count, 0], points[count, 1] = p0x + tau * dx, p0y + tau * dy
            count += 1
            done = True
        if i < found:
            k = rows[order[i]]
            rate = a[k, 0] * dx + a[k, 1] * dy
            sign = -1.0 if rate > 0.0 else 1.0  # leaves V (c rising) or enters it (c falling)
            slope, sx, sy = slope - abs(rate), sx + sign * a[k, 0], sy + sign * a[k, 1]
        start = end
    return count


# numba's np.argsort (quicksort) runs an insertion sort on up to this many keys; below it the
# same permutation is built in place, without the allocations
_SMALL_SORT = 15


@numba.njit(cache=True, inline="always")
def _insertion_argsort(keys, count, order):
    """``order[:count]`` = the argsort of ``keys[:count]`` (ties keep their index order)."""
    for i in range(count):
        order[i] = i
    for i in range(1, count):
        k = order[i]
        v = keys[k]
        j = i
        while j > 0 and v < keys[order[j - 1]]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = k


@numba.njit(cache=True)
def _least_objective(points, t, a, b, rho, first_values):
    """Index of the least-F point; a second pass compares F differences to a first pick u0.

    F reaches ρ·violation ≫ 1 on infeasible problems, so plain F values lose the digits that
    separate near-tied candidates; differences are formed from a_k·(u − u0) instead. The rows'
    values at a candidate are recomputed where needed (the same rounding each time); only those
    at u0 are kept (``first_values [N]``).
    """
    num = a.shape[0]
    first, first_f = 0, np.inf
    for c in range(points.shape[0]):
        f = (points[c, 0] - t[0]) ** 2 + (points[c, 1] - t[1]) ** 2
        for k in range(num):
            f += rho * max(-(a[k, 0] * points[c, 0] + a[k, 1] * points[c, 1] + b[k]), 0.0)
        if f < first_f:
            first, first_f = c, f
    ux, uy = points[first, 0], points[first, 1]
    for k in range(num):
        first_values[k] = a[k, 0] * ux + a[k, 1] * uy + b[k]
    best, best_df = first, 0.0
    for c in range(points.shape[0]):
        sx, sy = points[c, 0] - ux, points[c, 1] - uy
        df = sx * (points[c, 0] + ux - 2.0 * t[0]) + sy * (points[c, 1] + uy - 2.0 * t[1])
        for k in range(num):
            c_new = a[k, 0] * points[c, 0] + a[k, 1] * points[c, 1] + b[k]
            c_old = first_values[k]
            if c_new < 0.0 and c_old < 0.0:
                df -= rho * (a[k, 0] * sx + a[k, 1] * sy)
            else:
                df += rho * (max(-c_new, 0.0) - max(-c_old, 0.0))
        if df < best_df:
            best, best_df = c, df
    return best
