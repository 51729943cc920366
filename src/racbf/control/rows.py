"""The filter's constraint rows (:mod:`racbf.control.filter`), built in numpy in one pass.

A filter step has a handful of pairs, so torch's per-operation overhead (µs per call, tens of
calls per row kind) used to cost more than the arithmetic. Here every row kind of a step — the
pair rows at the actual headings, the two one-sided kink rows and the ``heading_margin`` rows —
comes from ONE call of the compiled barrier kernel (:func:`racbf.barrier_kernel.
barrier_terms_indexed`), which reads the pairs in place by index and turns agent i's heading
per row (the numbers of a gathered, turned copy); the kink rows are made one-sided in one
compiled pass and the rows are formed from the packed output with a few numpy operations. :func:`constraint_rows` and :func:`kink_rows` are views of the same
computation; they take numpy arrays or torch tensors and answer in the caller's kind.

Packed terms ``[P, 10]``: h, ∂h/∂x_i (4), ∂h/∂x_j (4), L_f h (the kernel's layout); with
g = [[0,0],[0,0],[1,0],[0,1]], L_{g_i}h = columns 3:5 and L_{g_j}h = columns 7:9.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Any, NamedTuple

import numba
import numpy as np

from racbf.arrays import like, numpy64, numpy_bool
from racbf.barrier import BarrierConfig, BarrierTerms
from racbf.barrier_kernel import (
    barrier_terms_indexed,
    barrier_terms_packed,
    kernel_array,
    pair_faults,
)
from racbf.constraints import bounded_gamma

if TYPE_CHECKING:  # the config lives with the filter, which imports this module
    import torch

    from racbf.control.filter import FilterConfig

__all__ = ["AffineRows", "ConstraintRows", "RowGroup", "RowTable", "numpy64"]

# the one-sided gradients are taken this far (rad) either side of a kink heading
ONE_SIDED = 1e-6
_QUARTER = 0.5 * math.pi
_LG_I, _LG_J = slice(3, 5), slice(7, 9)  # L_{g_i}h, L_{g_j}h in the packed terms


class ConstraintRows(NamedTuple):
    """Agent i's constraints ``lg · u_i + offset ≥ 0``, one per neighbour.

    Attributes:
        lg: ``[B, N, 2]`` L_{g_i}h.   offset: ``[B, N]`` the u_i-free part for the mode.
        terms: :class:`BarrierTerms` with fields ``[B, N, ...]`` seen from agent i.
    Masked rows hold zeros in every field; numpy arrays, or tensors for a caller that passed
    tensors.
    """

    lg: Any
    offset: Any
    terms: BarrierTerms


class AffineRows(NamedTuple):
    """Rows ``lg · u + offset ≥ 0`` on the input u = (a, ω) of B agents, M rows each: the one
    form in which every row enters the filter's QP beside the pair rows (road rows, a user's
    own rows; :class:`racbf.control.filter.SafetyFilter`'s ``extra``).

    Attributes:
        lg: ``[B, M, 2]`` the rows' input part (per m/s² of a, per rad/s of ω).
        offset: ``[B, M]`` the input-free part.
        mask: ``[B, M]`` bool, False = padding (its values are never read).
        owner: ``[B, M]`` int, the neighbour a row belongs to (its slot in the neighbour
            arrays) or −1 (a row of no neighbour); None = all −1. Read by
            :class:`racbf.agents.safety.SafetyFilter` (a neighbour's constraint value and
            slack are the worst over its rows); the QP does not use it.
        weight: the rows enter the QP multiplied by this (ℓ1 slack penalty ρ·weight), > 0.
    """

    lg: np.ndarray
    offset: np.ndarray
    mask: np.ndarray
    owner: np.ndarray | None = None
    weight: float = 1.0


class RowGroup(NamedTuple):
    """One kind of row for P pairs: the slots (b [P], n [P]), packed terms ``[P, 10]`` and the
    mode's offsets ``[P]`` (float64)."""

    b: np.ndarray
    n: np.ndarray
    packed: np.ndarray
    offset: np.ndarray


class RowTable(NamedTuple):
    """Every row of a step's groups (:func:`row_groups`) in one table, group after group: R
    rows with their slots (b, n ``[R]``), their group ``[R]`` (the index into the list that
    :meth:`groups` gives), packed terms ``[R, 10]`` and offsets ``[R]``; ``sizes`` the rows
    per group."""

    b: np.ndarray
    n: np.ndarray
    group: np.ndarray
    packed: np.ndarray
    offset: np.ndarray
    sizes: tuple[int, ...]

    def groups(self) -> list[RowGroup]:
        """The table as its groups, views of its rows in order."""
        edges = np.cumsum((0, *self.sizes))
        return [
            RowGroup(self.b[lo:hi], self.n[lo:hi], self.packed[lo:hi], self.offset[lo:hi])
            for lo, hi in itertools.pairwise(edges)
        ]


def row_groups(
    states: np.ndarray,
    extents: np.ndarray,
    nbr_states: np.ndarray,
    nbr_extents: np.ndarray,
    mask: np.ndarray,
    config: FilterConfig,
    gamma: np.ndarray | None,
    kinks: bool = True,
    margins: bool = True,
) -> list[RowGroup]:
    """The row groups of a step: [actual, (kink₊, kink₋ if ``kinks``), (θ + m, θ − m if
    ``margins`` and ``heading_margin`` > 0)], from one kernel call (:func:`row_table`'s rows).

    Args: float64 arrays shaped as in :func:`racbf.control.filter.constraint_rows`; ``gamma``
        ``[B, N]`` or None (γ ≡ 0). Kink groups hold only the pairs whose nearest kink heading
        lies within ``kink_margin`` (none when ``kinks`` is False, the margin negative or the
        mode ``none``).
    """
    table = row_table(states, extents, nbr_states, nbr_extents, mask, config, gamma, kinks, margins)
    return table.groups()


def row_table(
    states: np.ndarray,
    extents: np.ndarray,
    nbr_states: np.ndarray,
    nbr_extents: np.ndarray,
    mask: np.ndarray,
    config: FilterConfig,
    gamma: np.ndarray | None,
    kinks: bool = True,
    margins: bool = True,
) -> RowTable:
    """:func:`row_groups` as one :class:`RowTable` (the same rows, not split)."""
    kinked = kinks and config.kink_margin >= 0 and config.mode != "none"
    margined = margins and config.heading_margin > 0
    flat_states, flat_extents = nbr_states.reshape(-1, 4), nbr_extents.reshape(-1, 2)
    xi, xj = kernel_array(states, np.float64), kernel_array(flat_states, np.float64)
    b, n, j, near, every, turn = _plan(
        kernel_array(mask, np.bool_),
        xi,
        xj,
        float(config.kink_margin) if kinked else -1.0,
        float(config.heading_margin) if margined else 0.0,
    )
    pairs, kinked_pairs = b.shape[0], near.shape[0]
    sizes = (pairs,) + (kinked_pairs,) * (2 * kinked) + (pairs,) * (2 * margined)
    group = np.repeat(np.arange(len(sizes)), sizes)
    if pairs == 0:  # no pair: every group empty
        return RowTable(b, n, group, np.zeros((0, 10)), np.zeros(0), sizes)
    b_rows, j_rows = b[every], j[every]
    packed = _group_terms(
        states, extents, flat_states, flat_extents, b_rows, j_rows, turn, pairs, config.barrier
    )
    if kinked:  # both branches at once: rows [P, P + 2Q)
        _one_sided_rows(packed, pairs, near, turn[pairs : pairs + 2 * kinked_pairs], xi, xj, b, j)
    share = np.zeros(pairs) if gamma is None else gamma[b, n]
    offset = _offset(packed, share[every], config)
    return RowTable(b_rows, n[every], group, packed, offset, sizes)


# no fast-math: θ_k − θ_i and its distance to the nearest kink heading rounded as numpy rounds
# them (psi − rint(psi / (π/2))·(π/2)), so the rows are the same to the bit
@numba.njit(cache=True)
def _plan(mask, states, nbr_states, kink_margin, heading_margin):
    """The rows of a step's groups: the used slots (b, n ``[P]``), their flattened neighbour
    rows j ``[P]``, the kinked pairs ``near [Q]`` (|θ_j − θ_i − nearest kink| ≤ ``kink_margin``;
    none when it is negative), and per row of [actual P, kink₊ Q, kink₋ Q, (θ + m P, θ − m P
    when ``heading_margin`` > 0)] the pair it holds (``every``, an index into the P pairs) and
    agent i's heading offset ``turn`` (0 on the actual rows)."""
    num = mask.shape[1]
    pairs = 0
    for flag in mask.ravel():
        pairs += flag
    b = np.empty(pairs, np.int64)
    n = np.empty(pairs, np.int64)
    delta = np.empty(pairs)
    p = 0
    for row in range(mask.shape[0]):
        for col in range(num):
            if mask[row, col]:
                b[p], n[p] = row, col
                p += 1
    j = b * num + n
    kinks = 0
    if kink_margin >= 0.0:
        for p in range(pairs):
            psi = nbr_states[j[p], 3] - states[b[p], 3]
            delta[p] = psi - np.rint(psi / _QUARTER) * _QUARTER
            kinks += abs(delta[p]) <= kink_margin
    near = np.empty(kinks, np.int64)
    q = 0
    if kink_margin >= 0.0:
        for p in range(pairs):
            if abs(delta[p]) <= kink_margin:
                near[q] = p
                q += 1
    margined = heading_margin > 0.0
    size = pairs + 2 * kinks + 2 * pairs * margined
    every = np.empty(size, np.int64)
    turn = np.zeros(size)
    for p in range(pairs):
        every[p] = p
    for q in range(kinks):
        every[pairs + q] = every[pairs + kinks + q] = near[q]
        turn[pairs + q] = delta[near[q]] + ONE_SIDED
        turn[pairs + kinks + q] = delta[near[q]] + -ONE_SIDED
    if margined:
        start = pairs + 2 * kinks
        for p in range(pairs):
            every[start + p] = every[start + pairs + p] = p
            turn[start + p] = heading_margin
            turn[start + pairs + p] = -1.0 * heading_margin
    return b, n, j, near, every, turn


def _group_terms(
    states: np.ndarray,
    extents: np.ndarray,
    nbr_states: np.ndarray,
    nbr_extents: np.ndarray,
    pair_i: np.ndarray,
    pair_j: np.ndarray,
    turn: np.ndarray,
    plain: int,
    config: BarrierConfig,
) -> np.ndarray:
    """:func:`packed_terms` of the rows (``states[pair_i]`` with θ_i + ``turn`` after the first
    ``plain`` rows, ``nbr_states[pair_j]``), ``nbr_*`` flattened to ``[B·N, ...]``: the kernel
    reads the pairs in place; the torch path gets them gathered."""
    if config.backend == "torch":
        xi = states[pair_i]
        xi[plain:, 3] += turn[plain:]
        return packed_terms(xi, nbr_states[pair_j], extents[pair_i], nbr_extents[pair_j], config)
    # every pair is among the first `plain` rows
    faults = pair_faults(states, nbr_states, extents, nbr_extents, pair_i[:plain], pair_j[:plain])
    _raise_fault(*faults)
    return barrier_terms_indexed(
        states,
        nbr_states,
        extents,
        nbr_extents,
        pair_i,
        pair_j,
        turn,
        plain,
        config.num_samples - 1,
        config.dt,
        config.d_min,
        config.softmin_kappa,
        config.saturation,
    )


# no fast-math: each operation rounded as numpy rounds it, in numpy's order (np.minimum(h,
# h_b − ∂h_b/∂θ_i · shift); L_f h as products, then sums of two), so the rows are the same to
# the bit as when formed with numpy arrays
@numba.njit(cache=True)
def _one_sided_rows(packed, plain, near, shift, states, nbr_states, b, j):
    num = near.shape[0]
    for r in range(2 * num):
        row, p = plain + r, near[r % num]
        h, back = packed[p, 0], packed[row, 0] - packed[row, 4] * shift[r]
        packed[row, 0] = h if (h < back or math.isnan(h)) else back
        xi, xj = states[b[p]], nbr_states[j[p]]
        vix, viy = xi[2] * math.cos(xi[3]), xi[2] * math.sin(xi[3])
        vjx, vjy = xj[2] * math.cos(xj[3]), xj[2] * math.sin(xj[3])
        packed[row, 9] = (packed[row, 1] * vix + packed[row, 2] * viy) + (
            packed[row, 5] * vjx + packed[row, 6] * vjy
        )


def stacked_rows(
    table: RowTable, shape: tuple[int, int], affine: list[AffineRows]
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray, bool]:
    """A step's rows for the QP: the table's rows as R rows per neighbour slot (R = its number
    of groups; ``shape`` = (B, N)) and every row of the ``affine`` parts (float64 numpy, each
    at its weight).

    Returns:
        the slot layout lg ``[B, N, R, 2]``, offset and used ``[B, N, R]`` (zeros / False
        where a group has no row for the slot); the QP's rows lg ``[B, M, 2]``, offset and used
        ``[B, M]``: the slot layout's rows flattened (``N·R``), then each affine row masked and
        multiplied by its part's weight; each row's weight ``[M]`` (1 for the pair rows); and
        whether every value of the QP's rows is finite.
    """
    batch, num = shape
    groups = len(table.sizes)
    if len(affine) == 1:
        lg, offset, mask = affine[0].lg, affine[0].offset, affine[0].mask
        weight = np.full(mask.shape[1], float(affine[0].weight))
    elif affine:
        lg, offset, mask = (np.concatenate([p[k] for p in affine], 1) for k in range(3))
        weight = np.concatenate([np.full(p.mask.shape[1], float(p.weight)) for p in affine])
    else:
        lg, offset, mask, weight = (
            np.zeros((batch, 0, 2)),
            np.zeros((batch, 0)),
            np.zeros((batch, 0), bool),
            np.zeros(0),
        )
    b, n, group = (kernel_array(a, np.int64) for a in (table.b, table.n, table.group))
    packed, table_offset, rows_lg, rows_offset = (
        kernel_array(a, np.float64) for a in (table.packed, table.offset, lg, offset)
    )
    flags, weights = kernel_array(mask, np.bool_), kernel_array(weight, np.float64)
    out = _stacked_rows(
        b, n, group, packed, table_offset, rows_lg, rows_offset, flags, weights, batch, num, groups
    )
    slot_lg, slot_offset, slot_used, all_lg, all_offset, all_used, row_weight, finite = out
    return (
        (slot_lg, slot_offset, slot_used),
        (all_lg, all_offset, all_used),
        row_weight,
        finite,
    )


# no fast-math: values copied, an affine row's padding zeroed and the row times its weight
# (itself at weight 1), as numpy's where and product give them
@numba.njit(cache=True)
def _stacked_rows(b, n, group, packed, offset, lg, off, mask, weight, batch, num, groups):
    pairs, extra = num * groups, mask.shape[1]
    slot_lg, slot_offset = np.zeros((batch, num, groups, 2)), np.zeros((batch, num, groups))
    slot_used = np.zeros((batch, num, groups), dtype=np.bool_)
    all_lg, all_offset = np.empty((batch, pairs + extra, 2)), np.empty((batch, pairs + extra))
    all_used = np.empty((batch, pairs + extra), dtype=np.bool_)
    row_weight = np.ones(pairs + extra)
    row_weight[pairs:] = weight
    for k in range(b.shape[0]):
        slot_lg[b[k], n[k], group[k], 0] = packed[k, 3]
        slot_lg[b[k], n[k], group[k], 1] = packed[k, 4]
        slot_offset[b[k], n[k], group[k]] = offset[k]
        slot_used[b[k], n[k], group[k]] = True
    finite = True
    for i in range(batch):
        for j in range(num):
            for g in range(groups):
                r = j * groups + g
                all_lg[i, r, 0], all_lg[i, r, 1] = slot_lg[i, j, g, 0], slot_lg[i, j, g, 1]
                all_offset[i, r], all_used[i, r] = slot_offset[i, j, g], slot_used[i, j, g]
                finite = (
                    finite
                    and math.isfinite(all_lg[i, r, 0])
                    and math.isfinite(all_lg[i, r, 1])
                    and math.isfinite(all_offset[i, r])
                )
        for m in range(mask.shape[1]):
            w, r = weight[m], pairs + m
            values = (lg[i, m, 0], lg[i, m, 1], off[i, m]) if mask[i, m] else (0.0, 0.0, 0.0)
            if w != 1.0:
                values = (w * values[0], w * values[1], w * values[2])
            all_lg[i, r, 0], all_lg[i, r, 1], all_offset[i, r] = values
            all_used[i, r] = mask[i, m]
            finite = (
                finite
                and math.isfinite(values[0])
                and math.isfinite(values[1])
                and math.isfinite(values[2])
            )
    return slot_lg, slot_offset, slot_used, all_lg, all_offset, all_used, row_weight, finite


def slot_values(
    lg: np.ndarray,
    offset: np.ndarray,
    used: np.ndarray,
    mask: np.ndarray,
    u: np.ndarray,
    u_des: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows of each neighbour slot at ``u [B, 2]``: lg ``[B, N, R, 2]``, offset and used
    ``[B, N, R]``, ``mask [B, N]``. Returns each slot's slack max(0, −c) and constraint value
    c (the least lg·u + offset of its used rows; +inf without one), both ``[B, N]`` (0 and
    +inf where ``mask`` is False), and ‖u − u_des‖ ``[B]``."""
    batch, num = mask.shape
    slack, constraint, norm = np.empty((batch, num)), np.empty((batch, num)), np.empty(batch)
    _slot_values(
        kernel_array(lg, np.float64),
        kernel_array(offset, np.float64),
        kernel_array(used, np.bool_),
        kernel_array(mask, np.bool_),
        kernel_array(u, np.float64),
        kernel_array(u_des, np.float64),
        slack,
        constraint,
        norm,
    )
    return slack, constraint, norm


# no fast-math: lg·u + offset summed as numpy's sum over the last axis sums (from +0.0), the
# least as np.minimum keeps it, max(−c, 0) as np.maximum, ‖d‖ as √(d₀² + d₁²)
@numba.njit(cache=True)
def _slot_values(lg, offset, used, mask, u, u_des, slack, constraint, norm):
    for b in range(mask.shape[0]):
        for n in range(mask.shape[1]):
            least = np.inf
            for r in range(used.shape[2]):
                value = np.inf
                if used[b, n, r]:
                    value = (0.0 + lg[b, n, r, 0] * u[b, 0]) + lg[b, n, r, 1] * u[b, 1]
                    value = value + offset[b, n, r]
                if not (least <= value or math.isnan(least)):  # np.minimum's choice
                    least = value
            if mask[b, n]:
                constraint[b, n] = least
                neg = -least
                slack[b, n] = neg if (neg >= 0.0 or math.isnan(neg)) else 0.0
            else:
                constraint[b, n], slack[b, n] = np.inf, 0.0
        d0, d1 = u[b, 0] - u_des[b, 0], u[b, 1] - u_des[b, 1]
        norm[b] = math.sqrt(d0 * d0 + d1 * d1)


def owned_values(
    lg: np.ndarray,
    offset: np.ndarray,
    used: np.ndarray,
    owner: np.ndarray,
    u: np.ndarray,
    num: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The rows ``lg [B, M, 2]``, ``offset [B, M]`` (``used``, ``owner`` ``[B, M]``: the
    neighbour slot of a row, −1 for none) at the inputs ``u [B, 2]``: each of the ``num``
    neighbours' worst value ``[B, N]`` (min of lg·u + offset over its rows, +inf without one),
    and the violation max(0, −(lg·u + offset)) of the used rows of no neighbour ``[B, M]``
    (0 elsewhere)."""
    batch = used.shape[0]
    constraint, free = np.full((batch, num), np.inf), np.empty(used.shape)
    _owned_values(
        kernel_array(lg, np.float64),
        kernel_array(offset, np.float64),
        kernel_array(used, np.bool_),
        kernel_array(owner, np.int64),
        kernel_array(u, np.float64),
        constraint,
        free,
    )
    return constraint, free


# no fast-math: lg·u + offset as products, their sum, then the offset (numpy's einsum order)
@numba.njit(cache=True)
def _owned_values(lg, offset, used, owner, u, constraint, free):
    for b in range(used.shape[0]):
        for m in range(used.shape[1]):
            free[b, m] = 0.0
            if not used[b, m]:
                continue
            value = lg[b, m, 0] * u[b, 0] + lg[b, m, 1] * u[b, 1] + offset[b, m]
            slot = owner[b, m]
            if slot >= 0:
                constraint[b, slot] = min(constraint[b, slot], value)
            else:
                free[b, m] = max(-value, 0.0)


def _offset(packed: np.ndarray, gamma: np.ndarray, config: FilterConfig) -> np.ndarray:
    """The mode's u_i-free part (:mod:`racbf.constraints`, eqs. 6 and 8) ``[P]``."""
    h, lf = packed[:, 0], packed[:, 9]
    if config.mode == "worst_case":  # + min over the box 𝒰_j of L_{g_j}h·u_j, at a corner
        box, lg_j = config.other_bounds, packed[:, _LG_J]
        low = np.array((box.accel[0], box.yaw_rate[0]))
        high = np.array((box.accel[1], box.yaw_rate[1]))
        return config.alpha * h + lf + np.minimum(lg_j * low, lg_j * high).sum(-1)
    share = 0.5 * (config.alpha * h + lf)
    if config.gamma_bound == "even_share":
        gamma = bounded_gamma(gamma, share)
    return share - gamma


def packed_terms(
    xi: np.ndarray, xj: np.ndarray, ei: np.ndarray, ej: np.ndarray, config: BarrierConfig
) -> np.ndarray:
    """Packed barrier terms ``[P, 10]`` (module docstring) of pairs ``[P, 4]`` / ``[P, 2]``.

    The compiled kernel directly (what :func:`racbf.barrier.barrier_terms` runs on CPU, less
    its torch wrapping); the torch path when the config asks for it.
    """
    if xi.shape[0] == 0:
        return np.zeros((0, 10))
    if config.backend == "torch":
        import torch

        from racbf.barrier import barrier_terms

        as_t = torch.from_numpy
        t = barrier_terms(as_t(xi), as_t(xj), as_t(ei), as_t(ej), config)
        return torch.cat((t.h[:, None], t.grad_i, t.grad_j, t.lf_h[:, None]), -1).numpy()
    _raise_fault(
        not (np.isfinite(xi).all() and np.isfinite(xj).all()),
        not (np.isfinite(ei).all() and np.isfinite(ej).all()),
        not ((ei > 0).all() and (ej > 0).all()),
    )
    return barrier_terms_packed(
        xi,
        xj,
        ei,
        ej,
        config.num_samples - 1,
        config.dt,
        config.d_min,
        config.softmin_kappa,
        config.saturation,
    )


def _raise_fault(states: bool, extents: bool, sizes: bool) -> None:
    """The error for the first fault found among the pairs, if any."""
    if states:
        raise ValueError("state_i or state_j contains NaN or inf")
    if extents:
        raise ValueError("extent_i or extent_j contains NaN or inf")
    if sizes:
        raise ValueError("box extents (length, width) must be > 0")


def as_rows(group: RowGroup, shape: tuple[int, ...], reference: object) -> ConstraintRows:
    """A group scattered to :class:`ConstraintRows` ``[B, N]`` (zeros at the other slots):
    numpy arrays, or tensors of ``reference``'s dtype and device when it is a tensor."""
    full = np.zeros((*shape, 10))
    offset = np.zeros(shape)
    full[group.b, group.n] = group.packed
    offset[group.b, group.n] = group.offset
    t = like(full, reference)
    terms = BarrierTerms(
        t[..., 0], t[..., 1:5], t[..., 5:9], t[..., 9], t[..., _LG_I], t[..., _LG_J]
    )
    return ConstraintRows(terms.lg_i_h, like(offset, reference), terms)


def constraint_rows(
    states: np.ndarray | torch.Tensor,
    extents: np.ndarray | torch.Tensor,
    nbr_states: np.ndarray | torch.Tensor,
    nbr_extents: np.ndarray | torch.Tensor,
    mask: np.ndarray | torch.Tensor,
    config: FilterConfig,
    gamma: np.ndarray | torch.Tensor | None = None,
) -> ConstraintRows:
    """Barrier terms and constraint rows of the mode for B agents against N neighbours each.

    Args:
        states: ``[B, 4]``; extents: ``[B, 2]``; nbr_states: ``[B, N, 4]``; nbr_extents:
            ``[B, N, 2]``; mask: ``[B, N]`` bool (False = padding; its values are never read).
        config: the mode (``none`` gets the even-split rows, for diagnostics), α, bounds.
        gamma: ``[B, N]`` γ_i for mode ``learned`` (required there, refused elsewhere).
    Returns:
        :class:`ConstraintRows` in the kind of ``states`` (numpy, or tensors of its dtype).
    """
    arrays = check_inputs(states, extents, nbr_states, nbr_extents, mask, config, gamma)
    group = row_groups(*arrays[:5], config, arrays[5], kinks=False, margins=False)[0]
    return as_rows(group, tuple(mask.shape), states)


def kink_rows(
    states: np.ndarray | torch.Tensor,
    extents: np.ndarray | torch.Tensor,
    nbr_states: np.ndarray | torch.Tensor,
    nbr_extents: np.ndarray | torch.Tensor,
    mask: np.ndarray | torch.Tensor,
    config: FilterConfig,
    gamma: np.ndarray | torch.Tensor | None = None,
) -> tuple[list[ConstraintRows], Any]:
    """Rows of both one-sided branches of h at the nearest kink in θ_i
    (:mod:`racbf.control.filter`).

    Args: as :func:`constraint_rows`.
    Returns:
        (rows₊, rows₋) as :class:`ConstraintRows` ``[B, N]``, and ``near [B, N]`` bool: the
        pairs whose kink lies within ``kink_margin`` (the other pairs' rows are zeros).
    """
    arrays = check_inputs(states, extents, nbr_states, nbr_extents, mask, config, gamma)
    groups = row_groups(*arrays[:5], config, arrays[5], margins=False)
    shape = tuple(mask.shape)
    assert len(shape) == 2
    near = np.zeros(shape, dtype=bool)
    if len(groups) == 1:  # kink rows off
        empty = RowGroup(groups[0].b[:0], groups[0].n[:0], np.zeros((0, 10)), np.zeros(0))
        return [as_rows(empty, shape, states)] * 2, like(near, mask)
    near[groups[1].b, groups[1].n] = True
    return [as_rows(g, shape, states) for g in groups[1:3]], like(near, mask)


def check_inputs(
    states: Any,
    extents: Any,
    nbr_states: Any,
    nbr_extents: Any,
    mask: Any,
    config: FilterConfig,
    gamma: Any,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Check shapes and the γ rule; the inputs (numpy arrays or torch tensors) as float64
    numpy (mask as bool)."""
    mask_np = numpy_bool(mask)
    batch, num = mask_np.shape if mask_np.ndim == 2 else (-1, -1)
    expected = {
        "states": (states, (batch, 4)),
        "extents": (extents, (batch, 2)),
        "nbr_states": (nbr_states, (batch, num, 4)),
        "nbr_extents": (nbr_extents, (batch, num, 2)),
    }
    if mask_np.ndim != 2 or mask_np.dtype != np.bool_:
        raise ValueError(f"mask must be a bool [B, N] array, got {tuple(mask_np.shape)}")
    for name, (tensor, shape) in expected.items():
        if tuple(np.shape(tensor)) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(np.shape(tensor))}")
    if (gamma is None) == (config.mode == "learned"):
        raise ValueError("gamma [B, N] is required for mode 'learned' and only there")
    if gamma is not None and tuple(np.shape(gamma)) != (batch, num):
        raise ValueError(f"gamma must be [B, N] = {(batch, num)}")
    return (
        numpy64(states),
        numpy64(extents),
        numpy64(nbr_states),
        numpy64(nbr_extents),
        mask_np,
        None if gamma is None else numpy64(gamma),
    )
