"""Compiled CPU kernel for :func:`racbf.barrier.barrier_terms` (numba, parallel over pairs).

Same math as the torch path in :mod:`racbf.barrier` and :mod:`racbf.geometry` (octagon edge
coordinates affine in τ, contact normal and witness split, analytic gradients), fused into one
loop per pair so nothing of size ``[P, K, 8]`` is ever materialised; memory is O(P).

Per pair, exact up to float64 rounding and faster than visiting every sample:

- the relative position moves on a line through one fixed convex octagon, so sd(τ) is convex:
  a bisection on its slope finds the nearest sample, and a walk outwards from it stops once sd
  has risen by more than ``_NEGLIGIBLE / κ`` (every later sample is farther still);
- along the walk the closest feature (a face strip or a vertex cone) is reused while the point
  stays in its region, an O(1) test; the 8-edge search runs only when it leaves;
- the soft-min weights are taken relative to the smallest distance found, in a second pass over
  the kept samples.

Nothing is compiled with fast-math flags. With them, the rounding of the compiled code depended
on what else the process had compiled before the kernel (FMA contraction, decided after
inlining), so two processes on one machine could give different last bits for one pair, and the
on-disk cache kept whichever build came first; the closed loop carries such bits into visibly
different rollouts. Every operation is rounded as written, and the edge coordinates at a sample,
off₀ + τ·off_rate, are fused multiply-adds (:func:`_fma`), as the torch path forms them with
``torch.addcmul``: ties between edges (aligned boxes, headings on multiples of π/2) are broken
the same way in both.

The entry :func:`barrier_terms_indexed` reads the pairs of a batch in place by index (agent i's
heading turned per row, as the filter's kink and margin rows need); :func:`barrier_terms_packed`
is its case of gathered pairs. Tests check it against the torch path and an explicit-rollout
reference.
"""

from __future__ import annotations

import math
import types

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils
from numba.core import types as nbtypes
from numba.extending import intrinsic

_OUT = 10  # h, grad_i (4), grad_j (4), L_f h


@intrinsic
def _fma(typingctx, a, b, c):
    """a·b + c rounded once (LLVM's fma), as ``torch.addcmul`` forms the torch path's edge
    coordinates at each sample; float64 arguments."""
    sig = nbtypes.float64(nbtypes.float64, nbtypes.float64, nbtypes.float64)

    def codegen(context, builder, signature, args):
        double = ir.DoubleType()
        fnty = ir.FunctionType(double, [double, double, double])
        fma = cgutils.get_or_insert_function(builder.module, fnty, "llvm.fma.f64")
        return builder.call(fma, args)

    return sig, codegen


@numba.njit(cache=True, inline="always")
def _octagon(ci, si, hi, hj, li, wi, lj, wj, geo):
    """Fill ``geo[:, :7]`` rows: start(2) normal(2) length start_i(2), per edge.

    ``ci, si``: cos and sin of θ_i. φ is reduced from θ_j - θ_i exactly as the torch path does,
    so both choose the same side of every quadrant boundary (where ∂h/∂θ is one-sided).
    """
    half_pi = 0.5 * math.pi
    psi = hj - hi
    quarter = math.floor(psi / half_pi)
    phi = psi - quarter * half_pi
    odd = (quarter % 2.0) == 1.0
    c, s = math.cos(phi), math.sin(phi)
    a, b = 0.5 * li, 0.5 * wi
    a2, b2 = (0.5 * wj, 0.5 * lj) if odd else (0.5 * lj, 0.5 * wj)
    # box-i and box-j parts of vertices U_0..U_3 (box-i frame); U_{k+4} = -U_k
    pa = ((a, b), (a, b), (-a, b), (-a, b))
    pb = (
        (c * a2 + s * b2, s * a2 - c * b2),
        (c * a2 - s * b2, s * a2 + c * b2),
        (c * a2 - s * b2, s * a2 + c * b2),
        (-c * a2 - s * b2, -s * a2 + c * b2),
    )
    nrm = ((1.0, 0.0), (c, s), (0.0, 1.0), (-s, c))
    for k in range(8):
        sign = 1.0 if k < 4 else -1.0
        m = k % 4
        # edge k starts at vertex U_{k-1}
        p = (k + 7) % 8
        sp = 1.0 if p < 4 else -1.0
        mp = p % 4
        ax, ay = sp * pa[mp][0], sp * pa[mp][1]
        bx, by = sp * pb[mp][0], sp * pb[mp][1]
        vx, vy = sign * (pa[m][0] + pb[m][0]), sign * (pa[m][1] + pb[m][1])
        sx, sy = ax + bx, ay + by
        nx, ny = sign * nrm[m][0], sign * nrm[m][1]
        geo[k, 0] = ci * sx - si * sy
        geo[k, 1] = si * sx + ci * sy
        geo[k, 2] = ci * nx - si * ny
        geo[k, 3] = si * nx + ci * ny
        geo[k, 4] = math.sqrt((vx - sx) ** 2 + (vy - sy) ** 2)  # (libm hypot is slow)
        geo[k, 5] = ci * ax - si * ay
        geo[k, 6] = si * ax + ci * ay


# samples whose soft-min weight is below exp(-_NEGLIGIBLE) of the largest (sd more than
# _NEGLIGIBLE/κ above its minimum) change the float64 sums by less than one ulp, even all 101
# together; they are skipped
_NEGLIGIBLE = 50.0


@numba.njit(cache=True, inline="always")
def _closest(tau, off0, offr, al0, alr, geo):
    """Signed distance of the moving point from the octagon at τ and its closest feature.

    Returns (sd, edge, clamp, nx, ny, rate): the edge whose segment (or face) is closest, the
    clamped position along it, the outward unit normal and d sd/dτ (a subgradient at kinks).
    """
    best_in, k_in = -math.inf, 0
    for k in range(8):
        off = _fma(tau, offr[k], off0[k])
        if off > best_in:
            best_in, k_in = off, k
    if best_in > 0.0:
        # outside: the closest feature is the most violated edge or an endpoint of it; its
        # neighbours are checked too, for collinear edges of aligned boxes
        best_out, k_out = math.inf, 0
        for shift in range(7, 10):
            k = (k_in + shift) % 8
            off = _fma(tau, offr[k], off0[k])
            al = _fma(tau, alr[k], al0[k])
            be = al - min(max(al, 0.0), geo[k, 4])
            dsq = off * off + be * be
            if dsq < best_out:
                best_out, k_out = dsq, k
        k = k_out
        sd = math.sqrt(best_out)
        off = _fma(tau, offr[k], off0[k])
        al = _fma(tau, alr[k], al0[k])
        cl = min(max(al, 0.0), geo[k, 4])
        be = al - cl
        nx = (off * geo[k, 2] - be * geo[k, 3]) / sd
        ny = (off * geo[k, 3] + be * geo[k, 2]) / sd
        rate = (off * offr[k] + be * alr[k]) / sd
        return sd, k, cl, nx, ny, rate
    k = k_in
    al = _fma(tau, alr[k], al0[k])
    return best_in, k, min(max(al, 0.0), geo[k, 4]), geo[k, 2], geo[k, 3], offr[k]


# the closest feature of the octagon, as tracked from one sample to the next
_INSIDE, _FACE, _END, _START = 0, 1, 2, 3  # inside; an edge's face; its end or start vertex


@numba.njit(cache=True, inline="always")
def _closest_from(tau, edge, kind, off0, offr, al0, alr, geo):
    """:func:`_closest` at τ, reusing the previous sample's feature while the point stays in its
    Voronoi region (a face strip or a vertex cone of the convex octagon; O(1) to test).

    Returns (sd, edge, clamp, nx, ny, kind) with kind one of _INSIDE/_FACE/_END/_START.
    """
    if kind == _FACE:
        off = _fma(tau, offr[edge], off0[edge])
        al = _fma(tau, alr[edge], al0[edge])
        if off > 0.0 and 0.0 <= al <= geo[edge, 4]:
            return off, edge, al, geo[edge, 2], geo[edge, 3], _FACE
    elif kind == _END or kind == _START:
        other = (edge + 1) % 8 if kind == _END else (edge + 7) % 8
        al = _fma(tau, alr[edge], al0[edge])
        al_other = _fma(tau, alr[other], al0[other])
        cl = geo[edge, 4] if kind == _END else 0.0
        inside_cone = (
            (al >= cl and al_other <= 0.0)
            if kind == _END
            else (al <= 0.0 and al_other >= geo[other, 4])
        )
        if inside_cone:
            off = _fma(tau, offr[edge], off0[edge])
            be = al - cl
            sd = math.sqrt(off * off + be * be)
            if sd > 0.0:
                nx = (off * geo[edge, 2] - be * geo[edge, 3]) / sd
                ny = (off * geo[edge, 3] + be * geo[edge, 2]) / sd
                return sd, edge, cl, nx, ny, kind
    sd, k, cl, nx, ny, _ = _closest(tau, off0, offr, al0, alr, geo)
    if sd <= 0.0:
        kind = _INSIDE
    else:
        al = _fma(tau, alr[k], al0[k])
        kind = _FACE if al == cl else (_END if al > cl else _START)
    return sd, k, cl, nx, ny, kind


@numba.njit(cache=True, inline="always")
def _turns(k, cl, nx, ny, geo):
    """(n × w_i, n × w_j): the heading terms of the witness split of the closest point."""
    # box i's part of the closest point slides along even edges, box j's along odd ones
    slx, sly = -cl * geo[k, 3], cl * geo[k, 2]
    wix, wiy = geo[k, 5], geo[k, 6]
    wjx, wjy = geo[k, 0] - wix + slx, geo[k, 1] - wiy + sly
    if k % 2 == 0:
        wix += slx
        wiy += sly
        wjx -= slx
        wjy -= sly
    return nx * wiy - ny * wix, nx * wjy - ny * wjx


# in order (exp is taken in a loop of its own beforehand)
@numba.njit(cache=True)
def _weighted_sums(kept, count):
    """Σ w, Σ w n (2), Σ w τ n (2), Σ w turn_i, Σ w turn_j over ``kept[:count]`` with the
    weights w in column 0 (rows as in :func:`_pair_terms`)."""
    total = sn_x = sn_y = sm_x = sm_y = s_ti = s_tj = 0.0
    for row in range(count):
        w = kept[row, 0]
        total += w
        sn_x += w * kept[row, 1]
        sn_y += w * kept[row, 2]
        sm_x += w * kept[row, 3] * kept[row, 1]
        sm_y += w * kept[row, 3] * kept[row, 2]
        s_ti += w * kept[row, 4]
        s_tj += w * kept[row, 5]
    return total, sn_x, sn_y, sm_x, sm_y, s_ti, s_tj


@numba.njit(cache=True)
def _pair_terms(xi, hi, xj, ej, horizon_steps, dt, d_min, kappa, saturation, geo, kept, out):
    """Row ``out`` [10] for the pair (x_i with heading ``hi``, x_j); ``xi``, ``xj``: [4] states,
    ``ej``: [4] extents (l_i, w_i, l_j, w_j); ``geo [8, 11]`` and ``kept [K+1, 6]`` are scratch."""
    # samples farther than this above the minimum distance have negligible soft-min weight
    reach = _NEGLIGIBLE / kappa
    ci, si = math.cos(hi), math.sin(hi)
    cj, sj = math.cos(xj[3]), math.sin(xj[3])
    _octagon(ci, si, hi, xj[3], ej[0], ej[1], ej[2], ej[3], geo)
    qx, qy = xi[0] - xj[0], xi[1] - xj[1]
    rx = xi[2] * ci - xj[2] * cj
    ry = xi[2] * si - xj[2] * sj
    off0, offr, al0, alr = geo[:, 7], geo[:, 8], geo[:, 9], geo[:, 10]
    for k in range(8):
        nx, ny = geo[k, 2], geo[k, 3]
        tx, ty = -ny, nx
        relx, rely = qx - geo[k, 0], qy - geo[k, 1]
        off0[k] = relx * nx + rely * ny
        al0[k] = relx * tx + rely * ty
        offr[k] = rx * nx + ry * ny
        alr[k] = rx * tx + ry * ty
    # sd(τ) is convex (the signed distance of a convex set along a line), so only the
    # samples within `reach` of its minimum matter: find the first sample where sd stops
    # decreasing, then walk outwards until sd has risen by more than `reach`
    prune = math.hypot(rx, ry) * horizon_steps * dt > reach
    first = 0
    if prune:
        lo, hi = 0, horizon_steps
        while lo < hi:
            mid = (lo + hi) // 2
            if _closest(mid * dt, off0, offr, al0, alr, geo)[5] >= 0.0:
                hi = mid
            else:
                lo = mid + 1
        first = lo
    # the kept samples, as rows (sd, n_x, n_y, τ, turn_i, turn_j) of `kept`
    lowest, count = math.inf, 0
    edge, kind, first_edge, first_kind = 0, _INSIDE, 0, _INSIDE
    for direction in range(2):
        if direction == 0:
            start, stop, stride = first, horizon_steps + 1, 1
        else:
            start, stop, stride = first - 1, -1, -1
            edge, kind = first_edge, first_kind
        for step in range(start, stop, stride):
            tau = step * dt
            sd, edge, cl, nx, ny, kind = _closest_from(tau, edge, kind, off0, offr, al0, alr, geo)
            if step == first:
                first_edge, first_kind = edge, kind
            if prune and sd > lowest + reach:
                break
            lowest = min(lowest, sd)
            kept[count, 0], kept[count, 1], kept[count, 2], kept[count, 3] = sd, nx, ny, tau
            kept[count, 4], kept[count, 5] = _turns(edge, cl, nx, ny, geo)
            count += 1
    # soft-min weights relative to the smallest distance: w = exp(-κ (sd - min sd)) ≤ 1
    for row in range(count):
        kept[row, 0] = math.exp(-kappa * (kept[row, 0] - lowest))
    total, sn_x, sn_y, sm_x, sm_y, s_ti, s_tj = _weighted_sums(kept, count)
    h_raw = lowest - d_min - math.log(total) / kappa
    if saturation > 0.0:
        squashed = math.tanh(h_raw / (2.0 * saturation))
        h, dh = saturation * squashed, 0.5 * (1.0 - squashed * squashed)
    else:
        h, dh = h_raw, 1.0
    g = dh / total
    nsx, nsy, msx, msy = sn_x * g, sn_y * g, sm_x * g, sm_y * g
    vi, vj = xi[2], xj[2]
    out[0] = h
    out[1] = nsx
    out[2] = nsy
    out[3] = ci * msx + si * msy
    out[4] = vi * (-si * msx + ci * msy) + s_ti * g
    out[5] = -nsx
    out[6] = -nsy
    out[7] = -(cj * msx + sj * msy)
    out[8] = -vj * (-sj * msx + cj * msy) + s_tj * g
    out[9] = (nsx * vi * ci + nsy * vi * si) - (nsx * vj * cj + nsy * vj * sj)


_CHUNK = 64  # pairs per scratch allocation (and per unit of threaded work)


def _terms_loop(
    xi, xj, ei, ej, pair_i, pair_j, turn, plain, horizon_steps, dt, d_min, kappa, saturation, out
):
    num_rows = pair_i.shape[0]
    for chunk in numba.prange((num_rows + _CHUNK - 1) // _CHUNK):
        geo = np.empty((8, 11))
        kept = np.empty((horizon_steps + 1, 6))
        extents = np.empty(4)
        for r in range(chunk * _CHUNK, min(num_rows, (chunk + 1) * _CHUNK)):
            i, j = pair_i[r], pair_j[r]
            heading = xi[i, 3] if r < plain else xi[i, 3] + turn[r]
            extents[0], extents[1], extents[2], extents[3] = ei[i, 0], ei[i, 1], ej[j, 0], ej[j, 1]
            _pair_terms(
                xi[i],
                heading,
                xj[j],
                extents,
                horizon_steps,
                dt,
                d_min,
                kappa,
                saturation,
                geo,
                kept,
                out[r],
            )


# one compiled loop runs threaded for large batches; small batches (a filter step's handful of
# pairs) run it single-threaded, where waking the thread pool would cost more than the work
def _renamed(func, name: str):
    """A copy of ``func`` under another name: numba's on-disk cache is keyed by function name
    and line, so the threaded and the serial compilation of one loop need distinct names."""
    code = func.__code__.replace(co_name=name, co_qualname=name)
    copy = types.FunctionType(code, func.__globals__, name, func.__defaults__, func.__closure__)
    copy.__qualname__ = name
    return copy


_terms_parallel = numba.njit(cache=True, parallel=True)(
    _renamed(_terms_loop, "_terms_loop_parallel")
)
_terms_serial = numba.njit(cache=True)(_terms_loop)
PARALLEL_MIN_PAIRS = 512


def kernel_array(a: np.ndarray, dtype: type) -> np.ndarray:
    """``a`` as the one array type the compiled functions are built for: C-contiguous,
    writeable, of ``dtype`` (a copy where ``a`` is not; a read-only or strided view would be
    another type to numba, and another compilation)."""
    if type(a) is np.ndarray and a.dtype == dtype:
        flags = a.flags
        if flags.c_contiguous and flags.writeable:
            return a
    out: np.ndarray = np.ascontiguousarray(a, dtype=dtype)
    return out if out.flags.writeable else out.copy()


@numba.njit(cache=True)
def _pair_faults(xi, xj, ei, ej, pair_i, pair_j):
    """(states non-finite, extents non-finite, extents not > 0) over the indexed pairs."""
    states = extents = sizes = False
    for r in range(pair_i.shape[0]):
        i, j = pair_i[r], pair_j[r]
        for c in range(4):
            states |= not (math.isfinite(xi[i, c]) and math.isfinite(xj[j, c]))
        for c in range(2):
            extents |= not (math.isfinite(ei[i, c]) and math.isfinite(ej[j, c]))
            sizes |= not (ei[i, c] > 0.0 and ej[j, c] > 0.0)
    return states, extents, sizes


def pair_faults(
    xi: np.ndarray,
    xj: np.ndarray,
    ei: np.ndarray,
    ej: np.ndarray,
    pair_i: np.ndarray,
    pair_j: np.ndarray,
) -> tuple[bool, bool, bool]:
    """Whether any pair (``xi[pair_i[r]]``, ``xj[pair_j[r]]``; arrays as in
    :func:`barrier_terms_indexed`) has a non-finite state, a non-finite extent, or an extent
    that is not > 0; nothing is gathered."""
    arrays = (kernel_array(a, np.float64) for a in (xi, xj, ei, ej))
    index = (kernel_array(a, np.int64) for a in (pair_i, pair_j))
    states, extents, sizes = _pair_faults(*arrays, *index)
    return bool(states), bool(extents), bool(sizes)


def barrier_terms_packed(
    xi: np.ndarray,
    xj: np.ndarray,
    ei: np.ndarray,
    ej: np.ndarray,
    horizon_steps: int,
    dt: float,
    d_min: float,
    kappa: float,
    saturation: float,
) -> np.ndarray:
    """``[P, 10]`` float64 rows (h, ∂h/∂x_i, ∂h/∂x_j, L_f h) from float64 ``[P, 4]``/``[P, 2]``."""
    every = np.arange(xi.shape[0])
    return barrier_terms_indexed(
        xi,
        xj,
        ei,
        ej,
        every,
        every,
        np.zeros(0),
        xi.shape[0],
        horizon_steps,
        dt,
        d_min,
        kappa,
        saturation,
    )


def barrier_terms_indexed(
    xi: np.ndarray,
    xj: np.ndarray,
    ei: np.ndarray,
    ej: np.ndarray,
    pair_i: np.ndarray,
    pair_j: np.ndarray,
    turn: np.ndarray,
    plain: int,
    horizon_steps: int,
    dt: float,
    d_min: float,
    kappa: float,
    saturation: float,
) -> np.ndarray:
    """:func:`barrier_terms_packed` of R pairs picked by index, without gathering them.

    Row r is the pair (``xi[pair_i[r]]``, ``xj[pair_j[r]]``) with extents ``ei[pair_i[r]]``,
    ``ej[pair_j[r]]``: ``xi``/``xj`` float64 ``[*, 4]``, ``ei``/``ej`` ``[*, 2]``, indices int
    ``[R]``. The first ``plain`` rows keep θ_i; row r ≥ ``plain`` has θ_i + ``turn[r]`` (float64
    ``[R]``, its first ``plain`` entries unread), the same numbers as a gathered copy whose
    heading was turned. Returns ``[R, 10]``.
    """
    rows = pair_i.shape[0]
    out = np.empty((rows, _OUT))
    kernel = _terms_parallel if rows >= PARALLEL_MIN_PAIRS else _terms_serial
    xi64, xj64, ei64, ej64, turn64 = (kernel_array(a, np.float64) for a in (xi, xj, ei, ej, turn))
    index_i, index_j = (kernel_array(a, np.int64) for a in (pair_i, pair_j))
    kernel(
        xi64,
        xj64,
        ei64,
        ej64,
        index_i,
        index_j,
        turn64,
        plain,
        horizon_steps,
        dt,
        d_min,
        kappa,
        saturation,
        out,
    )
    return out
