"""Benchmark: pairs/s for h + both gradients (barrier_terms) against the naive baseline.

    python bench/barrier.py [--pairs 4096 100000] [--repeats 5] [--device cpu|cuda]

Pairs are drawn like traffic: centres within 30 m, speeds 0–15 m/s, any headings, car-sized
boxes. Prints a table of pairs/s (median over repeats) for the naive baseline
(bench/naive_barrier.py: explicit rollout, corner/edge distances, autograd), the torch path and
the default path of ``barrier_terms``, and the speed-up over the baseline measured in this run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from naive_barrier import naive_barrier_and_gradients

from racbf.barrier import BarrierConfig, barrier_terms


def traffic_pairs(n: int, device: str, dtype=torch.float32, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    xi = torch.zeros(n, 4, dtype=dtype)
    xj = torch.zeros(n, 4, dtype=dtype)
    radius = 30.0 * torch.rand(n, generator=g).sqrt()
    bearing = 2 * torch.pi * torch.rand(n, generator=g)
    xj[:, 0], xj[:, 1] = radius * torch.cos(bearing), radius * torch.sin(bearing)
    for x in (xi, xj):
        x[:, 2] = 15.0 * torch.rand(n, generator=g)
        x[:, 3] = 2 * torch.pi * torch.rand(n, generator=g) - torch.pi
    ext = torch.tensor([4.5, 1.9], dtype=dtype) + torch.rand(n, 2, generator=g, dtype=dtype)
    ext_j = ext.roll(1, 0)
    return [t.to(device) for t in (xi, xj, ext, ext_j)]


def pairs_per_second(fn, n: int, repeats: int, device: str) -> float:
    fn()  # warm-up (and JIT compilation)
    times = []
    for _ in range(repeats):
        if device == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return n / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, nargs="+", default=[4096, 100_000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--naive-repeats", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {args.device}")
    print(f"{'pairs':>8} {'naive':>12} {'torch path':>12} {'default':>12} {'speed-up':>9}")
    for n in args.pairs:
        xi, xj, ei, ej = traffic_pairs(n, args.device)
        batch = (xi, xj, ei, ej)
        naive = pairs_per_second(lambda b=batch: naive_barrier_and_gradients(*b), n,
                                 args.naive_repeats, args.device)
        torch_path = pairs_per_second(
            lambda b=batch: barrier_terms(*b, BarrierConfig(backend="torch")), n, args.repeats,
            args.device)
        default = pairs_per_second(lambda b=batch: barrier_terms(*b), n, args.repeats,
                                   args.device)
        print(f"{n:>8} {naive:>12,.0f} {torch_path:>12,.0f} {default:>12,.0f} "
              f"{default / naive:>8.0f}x")


if __name__ == "__main__":
    main()
