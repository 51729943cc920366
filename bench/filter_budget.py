"""Benchmark: where the batched filter's time goes, against what 100k agents/s allows.

    python bench/filter_budget.py [--batch 256] [--repeats 300] [--goal 100000]

bench/filter.py's traffic (``--batch`` agents × 8 neighbours, numpy inputs) through the default
:class:`racbf.control.SafetyFilter`. Calls of each part, one after the other ``--repeats``
times, are timed (minimum and median, ms): the whole filter; its row table
(:func:`racbf.control.rows.row_table`); the barrier kernel's call inside it, threaded as the
filter runs it and the same rows on one thread; and the QP on the filter's own rows
(:func:`racbf.control.fast_qp.solve_weighted`, as the filter's first solve calls it). It also
prints the kernel's rows (pairs, and the two one-sided rows of each kinked pair), the samples
of the backup flow that the soft-min keeps per row (sd within 50/κ of the row's minimum, all
101 where the flow moves less than that), the time of one ``exp`` in a compiled loop, and the
wall time and CPU time (the machine's cores) that one call may take at ``--goal`` agents/s.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numba
import numpy as np
import torch
from filter import traffic

from racbf import barrier_kernel
from racbf.barrier import _flow_distances
from racbf.control import FilterConfig, SafetyFilter, fast_qp
from racbf.control import rows as row_module


def captured_calls(run, module, name):
    """The argument tuples of every call of ``module.name`` made by ``run()``."""
    calls, original = [], getattr(module, name)

    def record(*args):
        calls.append(args)
        return original(*args)

    setattr(module, name, record)
    try:
        run()
    finally:
        setattr(module, name, original)
    return calls


def kept_samples(args: tuple, config: FilterConfig) -> np.ndarray:
    """``[R]`` the samples the kernel's soft-min keeps for each of its rows (module docstring)."""
    xi, xj, ei, ej, pair_i, pair_j, turn, plain = args[:8]
    first = xi[pair_i].copy()
    first[plain:, 3] += turn[plain:]
    second = xj[pair_j]
    barrier = config.barrier
    tau = barrier.sample_times(torch.float64, torch.device("cpu"))
    as_t = torch.from_numpy
    sd = _flow_distances(
        as_t(first), as_t(second), as_t(ei[pair_i]), as_t(ej[pair_j]), tau
    ).sd.numpy()
    reach = barrier_kernel._NEGLIGIBLE / barrier.softmin_kappa
    rate = np.hypot(
        first[:, 2] * np.cos(first[:, 3]) - second[:, 2] * np.cos(second[:, 3]),
        first[:, 2] * np.sin(first[:, 3]) - second[:, 2] * np.sin(second[:, 3]),
    )
    near = (sd <= sd.min(1, keepdims=True) + reach).sum(1)
    return np.where(rate * barrier.horizon > reach, near, sd.shape[1])


@numba.njit
def _exp_loop(x, out):
    for i in range(x.shape[0]):
        out[i] = math.exp(x[i])


@numba.njit
def _affine_loop(x, out):
    for i in range(x.shape[0]):
        out[i] = x[i] * 1.0001 + 0.3


def exp_ns() -> float:
    """ns of one ``math.exp`` in a compiled loop, less the same loop's affine map."""
    x = -50.0 * np.random.default_rng(0).random(1_000_000)
    out = np.empty_like(x)
    best: dict[object, float] = {}
    for fn in (_exp_loop, _affine_loop) * 6:
        fn(x, out)
        start = time.perf_counter()
        fn(x, out)
        best[fn] = min(best.get(fn, math.inf), time.perf_counter() - start)
    return 1e9 * (best[_exp_loop] - best[_affine_loop]) / x.shape[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--goal", type=float, default=100_000.0, help="agents/s")
    args = parser.parse_args()
    torch.set_num_threads(1)
    states, ext, nbr, nbr_ext, mask, u_des = (
        np.ascontiguousarray(t.numpy()) for t in traffic(args.batch, 8, seed=1)
    )
    cfg = FilterConfig()
    filt = SafetyFilter(cfg)

    def whole():
        return filt(states, ext, nbr, nbr_ext, mask, u_des)

    kernel_args = captured_calls(whole, row_module, "barrier_terms_indexed")[0]
    qp_args = captured_calls(whole, fast_qp, "solve_weighted")[0]
    prepared = [barrier_kernel.kernel_array(a, np.float64) for a in kernel_args[:4]]
    serial_args = (*prepared, *kernel_args[4:], np.empty((kernel_args[4].shape[0], 10)))
    parts = {
        "filter": whole,
        "row table": lambda: row_module.row_table(states, ext, nbr, nbr_ext, mask, cfg, None),
        "barrier kernel, threaded": lambda: barrier_kernel.barrier_terms_indexed(*kernel_args),
        "barrier kernel, one thread": lambda: barrier_kernel._terms_serial(*serial_args),
        "QP": lambda: fast_qp.solve_weighted(*qp_args),
    }
    times: dict[str, list[float]] = {name: [] for name in parts}
    for fn in parts.values():
        fn()
    for _ in range(args.repeats):
        for name, fn in parts.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    rows, pairs = kernel_args[4].shape[0], kernel_args[7]
    kept = kept_samples(kernel_args, cfg)
    cores = len(os.sched_getaffinity(0))
    budget = args.batch / args.goal
    kinked = (rows - pairs) // 2
    print(f"{args.batch} agents × 8 neighbours: {rows} kernel rows, {pairs} pairs + 2 × {kinked}")
    print(f"kept samples per row: mean {kept.mean():.1f}, median {np.median(kept):.0f} of 101")
    print(f"one exp in a compiled loop: {exp_ns():.2f} ns")
    print(f"{'part':28s} {'min ms':>8s} {'median ms':>10s}")
    for name, values in times.items():
        print(f"{name:28s} {1e3 * min(values):8.3f} {1e3 * statistics.median(values):10.3f}")
    filter_median = statistics.median(times["filter"])
    print(f"filter: {args.batch / filter_median:,.0f} agents/s (median)")
    print(
        f"at {args.goal:,.0f} agents/s a call may take {1e3 * budget:.3f} ms, "
        f"{1e3 * budget * cores:.3f} ms of CPU on {cores} cores"
    )


if __name__ == "__main__":
    main()
