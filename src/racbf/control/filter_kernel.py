"""Compiled passes of the control filter's step (:mod:`racbf.control.filter`) over its small
arrays, each value rounded as the numpy expressions it replaces round it (no fast-math).

numpy sums a float64 axis from +0.0, adding the pairwise sum of its values
(:func:`pairwise_sum`: up to 8 values one after another, up to 128 in eight interleaved
accumulators, longer runs split in halves); the passes here sum in the same order.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_BLOCK = 128  # numpy's PW_BLOCKSIZE


@numba.njit(cache=True)
def _block_sum(values: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise sum of ``values[lo : lo + n]`` for n <= 128 (no split)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += values[i]
        return res
    r0, r1, r2, r3 = values[lo], values[lo + 1], values[lo + 2], values[lo + 3]
    r4, r5, r6, r7 = values[lo + 4], values[lo + 5], values[lo + 6], values[lo + 7]
    i = 8
    while i < n - (n % 8):
        k = lo + i
        r0 += values[k]
        r1 += values[k + 1]
        r2 += values[k + 2]
        r3 += values[k + 3]
        r4 += values[k + 4]
        r5 += values[k + 5]
        r6 += values[k + 6]
        r7 += values[k + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += values[lo + i]
        i += 1
    return res


@numba.njit(cache=True)
def pairwise_sum(values: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise sum of ``values[lo : lo + n]`` (float64, 1-D): runs longer than 128
    split in halves (the first a multiple of 8 long), the halves' sums added. An explicit
    stack stands for the recursion (numba does not cache recursive functions)."""
    if n <= _BLOCK:
        return _block_sum(values, lo, n)
    # frames (lo, n, stage, left sum); stage 0: left half next, 1: right half next
    starts, sizes = np.empty(64, np.int64), np.empty(64, np.int64)
    stages, lefts = np.zeros(64, np.int64), np.zeros(64)
    starts[0], sizes[0], depth, result = lo, n, 0, 0.0
    while depth >= 0:
        start, size = starts[depth], sizes[depth]
        if size <= _BLOCK:
            result = _block_sum(values, start, size)
            depth -= 1
        else:
            half = size // 2
            half -= half % 8
            if stages[depth] == 0:
                stages[depth] = 1
                starts[depth + 1], sizes[depth + 1], stages[depth + 1] = start, half, 0
                depth += 1
                continue
            if stages[depth] == 1:
                stages[depth], lefts[depth] = 2, result
                starts[depth + 1], sizes[depth + 1] = start + half, size - half
                stages[depth + 1] = 0
                depth += 1
                continue
            result = lefts[depth] + result
            depth -= 1
    return result


@numba.njit(cache=True)
def _total_violation(lg, offset, mask, u, out):
    rows = mask.shape[1]
    violation = np.empty(rows)
    for b in range(mask.shape[0]):
        for m in range(rows):
            value = 0.0
            if mask[b, m]:
                value = (0.0 + ((0.0 + lg[b, m, 0] * u[b, 0]) + lg[b, m, 1] * u[b, 1])) + offset[
                    b, m
                ]
                neg = -value
                value = neg if (neg >= 0.0 or math.isnan(neg)) else 0.0  # np.maximum(−v, 0)
            violation[m] = value
        out[b] = 0.0 + pairwise_sum(violation, 0, rows)


def total_violation(
    lg: np.ndarray, offset: np.ndarray, mask: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """``[B]`` the summed violation max(0, −(lg·u + offset)) of the used rows (``mask``) at
    ``u [B, 2]``: lg ``[B, M, 2]``, offset and mask ``[B, M]`` (float64, bool), the sum of
    ``np.where(mask, np.maximum(-((lg * u[:, None]).sum(-1) + offset), 0), 0).sum(-1)``."""
    out = np.empty(mask.shape[0])
    _total_violation(lg, offset, mask, u, out)
    return out


@numba.njit(cache=True)
def _masked(values, mask, out):
    flat, keep = values.reshape(mask.size, -1), mask.reshape(-1)
    rows = out.reshape(mask.size, -1)
    for r in range(keep.shape[0]):
        for c in range(flat.shape[1]):
            rows[r, c] = flat[r, c] if keep[r] else 0.0


def masked(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """A float64 copy of ``values`` (``mask``'s shape, or it with one more axis) with the
    entries of the rows where ``mask`` is False set to 0.0 (C-contiguous inputs)."""
    out = np.empty(values.shape)
    if out.size:
        _masked(values, mask, out)
    return out
