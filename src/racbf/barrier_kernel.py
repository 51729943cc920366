"""Compiled CPU kernel for :func:`racbf.barrier.barrier_terms` (numba, parallel over pairs).

Same math as the torch path in :mod:`racbf.barrier` and :mod:`racbf.geometry` (octagon edge
coordinates affine in τ, contact normal and witness split, analytic gradients), fused into one
loop per pair so nothing of size ``[P, K, 8]`` is ever materialised. The soft-min and its
weighted sums are accumulated in a single streaming pass (online log-sum-exp), so memory is
O(P). Tests check it against the torch path and an explicit-rollout reference.
"""

from __future__ import annotations

import math
import types

import numba
import numpy as np

_OUT = 10  # h, grad_i (4), grad_j (4), L_f h


@numba.njit(cache=True, inline="always")
def _octagon(hi, hj, li, wi, lj, wj, geo):
    """Fill ``geo [8, 8]`` rows: start(2) normal(2) length start_i(2) unused, per edge."""
    half_pi = 0.5 * math.pi
    psi = hj - hi
    quarter = math.floor(psi / half_pi)
    phi = psi - quarter * half_pi
    odd = (quarter % 2.0) == 1.0
    a, b = 0.5 * li, 0.5 * wi
    a2, b2 = (0.5 * wj, 0.5 * lj) if odd else (0.5 * lj, 0.5 * wj)
    c, s = math.cos(phi), math.sin(phi)
    # box-i and box-j parts of vertices U_0..U_3 (box-i frame); U_{k+4} = -U_k
    pa = ((a, b), (a, b), (-a, b), (-a, b))
    pb = ((c * a2 + s * b2, s * a2 - c * b2), (c * a2 - s * b2, s * a2 + c * b2),
          (c * a2 - s * b2, s * a2 + c * b2), (-c * a2 - s * b2, -s * a2 + c * b2))
    nrm = ((1.0, 0.0), (c, s), (0.0, 1.0), (-s, c))
    ch, sh = math.cos(hi), math.sin(hi)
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
        geo[k, 0] = ch * sx - sh * sy
        geo[k, 1] = sh * sx + ch * sy
        geo[k, 2] = ch * nx - sh * ny
        geo[k, 3] = sh * nx + ch * ny
        geo[k, 4] = math.hypot(vx - sx, vy - sy)
        geo[k, 5] = ch * ax - sh * ay
        geo[k, 6] = sh * ax + ch * ay


# IEEE-safe subset of fast-math: infinities are used as sentinels, so no 'ninf'/'nnan'
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
# a sample whose soft-min weight is below exp(-_NEGLIGIBLE) of the running maximum changes the
# float64 sums by less than one ulp; its exp() is skipped
_NEGLIGIBLE = 50.0


def _terms_loop(xi, xj, ei, ej, horizon_steps, dt, d_min, kappa, saturation, out):
    num_pairs = xi.shape[0]
    for p in numba.prange(num_pairs):
        geo = np.empty((8, 8))
        _octagon(xi[p, 3], xj[p, 3], ei[p, 0], ei[p, 1], ej[p, 0], ej[p, 1], geo)
        ci, si = math.cos(xi[p, 3]), math.sin(xi[p, 3])
        cj, sj = math.cos(xj[p, 3]), math.sin(xj[p, 3])
        qx, qy = xi[p, 0] - xj[p, 0], xi[p, 1] - xj[p, 1]
        rx = xi[p, 2] * ci - xj[p, 2] * cj
        ry = xi[p, 2] * si - xj[p, 2] * sj
        off0 = np.empty(8)
        offr = np.empty(8)
        al0 = np.empty(8)
        alr = np.empty(8)
        for k in range(8):
            nx, ny = geo[k, 2], geo[k, 3]
            tx, ty = -ny, nx
            relx, rely = qx - geo[k, 0], qy - geo[k, 1]
            off0[k] = relx * nx + rely * ny
            al0[k] = relx * tx + rely * ty
            offr[k] = rx * nx + ry * ny
            alr[k] = rx * tx + ry * ty
        zmax = -math.inf
        total = 0.0
        acc = np.zeros(6)
        for step in range(horizon_steps + 1):
            tau = step * dt
            best_in, k_in = -math.inf, 0
            for k in range(8):
                off = off0[k] + tau * offr[k]
                if off > best_in:
                    best_in, k_in = off, k
            if best_in > 0.0:
                # outside: the closest feature is the most violated edge or an endpoint of it;
                # its neighbours are checked too, for collinear edges of aligned boxes
                best_out, k_out = math.inf, 0
                for shift in range(7, 10):
                    k = (k_in + shift) % 8
                    off = off0[k] + tau * offr[k]
                    al = al0[k] + tau * alr[k]
                    be = al - min(max(al, 0.0), geo[k, 4])
                    dsq = off * off + be * be
                    if dsq < best_out:
                        best_out, k_out = dsq, k
                k = k_out
                sd = math.sqrt(best_out)
                off = off0[k] + tau * offr[k]
                al = al0[k] + tau * alr[k]
                cl = min(max(al, 0.0), geo[k, 4])
                be = al - cl
                nx = (off * geo[k, 2] - be * geo[k, 3]) / sd
                ny = (off * geo[k, 3] + be * geo[k, 2]) / sd
            else:
                k = k_in
                sd = best_in
                al = al0[k] + tau * alr[k]
                cl = min(max(al, 0.0), geo[k, 4])
                nx, ny = geo[k, 2], geo[k, 3]
            # witness split of the closest point: box i's part slides along even edges
            slx, sly = -cl * geo[k, 3], cl * geo[k, 2]
            wix, wiy = geo[k, 5], geo[k, 6]
            wjx, wjy = geo[k, 0] - wix + slx, geo[k, 1] - wiy + sly
            if k % 2 == 0:
                wix += slx
                wiy += sly
                wjx -= slx
                wjy -= sly
            turn_i = nx * wiy - ny * wix
            turn_j = nx * wjy - ny * wjx
            z = -kappa * (sd - d_min)
            if z > zmax:
                scale = math.exp(zmax - z) if total > 0.0 else 0.0
                total = total * scale + 1.0
                for m in range(6):
                    acc[m] *= scale
                zmax, w = z, 1.0
            elif z > zmax - _NEGLIGIBLE:
                w = math.exp(z - zmax)
                total += w
            else:
                continue
            acc[0] += w * nx
            acc[1] += w * ny
            acc[2] += w * tau * nx
            acc[3] += w * tau * ny
            acc[4] += w * turn_i
            acc[5] += w * turn_j
        h_raw = -(zmax + math.log(total)) / kappa
        if saturation > 0.0:
            squashed = math.tanh(h_raw / (2.0 * saturation))
            h, dh = saturation * squashed, 0.5 * (1.0 - squashed * squashed)
        else:
            h, dh = h_raw, 1.0
        g = dh / total
        nsx, nsy, msx, msy = acc[0] * g, acc[1] * g, acc[2] * g, acc[3] * g
        vi, vj = xi[p, 2], xj[p, 2]
        out[p, 0] = h
        out[p, 1] = nsx
        out[p, 2] = nsy
        out[p, 3] = ci * msx + si * msy
        out[p, 4] = vi * (-si * msx + ci * msy) + acc[4] * g
        out[p, 5] = -nsx
        out[p, 6] = -nsy
        out[p, 7] = -(cj * msx + sj * msy)
        out[p, 8] = -vj * (-sj * msx + cj * msy) + acc[5] * g
        out[p, 9] = (nsx * vi * ci + nsy * vi * si) - (nsx * vj * cj + nsy * vj * sj)


# one compiled loop runs threaded for large batches; small batches (a filter step's handful of
# pairs) run it single-threaded, where waking the thread pool would cost more than the work
def _renamed(func, name: str):
    """A copy of ``func`` under another name: numba's on-disk cache is keyed by function name
    and line, so the threaded and the serial compilation of one loop need distinct names."""
    code = func.__code__.replace(co_name=name, co_qualname=name)
    copy = types.FunctionType(code, func.__globals__, name, func.__defaults__, func.__closure__)
    copy.__qualname__ = name
    return copy


_terms_parallel = numba.njit(cache=True, parallel=True, fastmath=_FAST)(
    _renamed(_terms_loop, "_terms_loop_parallel"))
_terms_serial = numba.njit(cache=True, fastmath=_FAST)(_terms_loop)
PARALLEL_MIN_PAIRS = 512


def barrier_terms_packed(xi: np.ndarray, xj: np.ndarray, ei: np.ndarray, ej: np.ndarray,
                         horizon_steps: int, dt: float, d_min: float, kappa: float,
                         saturation: float) -> np.ndarray:
    """``[P, 10]`` float64 rows (h, ∂h/∂x_i, ∂h/∂x_j, L_f h) from float64 ``[P, 4]``/``[P, 2]``."""
    out = np.empty((xi.shape[0], _OUT))
    kernel = _terms_parallel if xi.shape[0] >= PARALLEL_MIN_PAIRS else _terms_serial
    kernel(np.ascontiguousarray(xi, dtype=np.float64),
                  np.ascontiguousarray(xj, dtype=np.float64),
                  np.ascontiguousarray(ei, dtype=np.float64),
                  np.ascontiguousarray(ej, dtype=np.float64),
                  horizon_steps, dt, d_min, kappa, saturation, out)
    return out
