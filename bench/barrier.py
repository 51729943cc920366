"""Benchmark: pairs/s for h + both gradients (barrier_terms) against the naive baseline.

    python bench/barrier.py [--pairs 4096 100000] [--repeats 5] [--device cpu|cuda]
                            [--memory-pairs 100000 400000]

Pairs are drawn like traffic: centres within 30 m, speeds 0–15 m/s, any headings, car-sized
boxes. Prints a table of pairs/s (median over repeats) for the naive baseline
(bench/naive_barrier.py: explicit rollout, corner/edge distances, autograd), the torch path and
the default path of ``barrier_terms``, and the speed-up over the baseline measured in this run.
Then the peak memory of the default path per pair at ``--memory-pairs`` (Linux): each size runs
in a fresh process, and the figure is the peak resident set during the call minus the resident
set just before it.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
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


def peak_memory_bytes(n: int) -> int:
    """Peak resident memory one default-path call adds to a fresh process, bytes (Linux: freed
    heap is trimmed and the high-water mark reset just before the call)."""
    here = str(Path(__file__).parent)
    script = "\n".join(
        (
            f"import ctypes, sys; sys.path.insert(0, {here!r})",
            "from barrier import traffic_pairs",
            "from racbf.barrier import barrier_terms",
            "def kib(key):",
            "    return next(int(x.split()[1]) for x in open('/proc/self/status') if x.startswith(key))",
            "barrier_terms(*traffic_pairs(64, 'cpu'))",  # compile / load the kernel first
            f"batch = traffic_pairs({n}, 'cpu')",
            "ctypes.CDLL('libc.so.6').malloc_trim(0)",
            "open('/proc/self/clear_refs', 'w').write('5')",
            "before = kib('VmRSS')",
            "barrier_terms(*batch)",
            "print(kib('VmHWM') - before)",
        )
    )
    out = subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, text=True)
    return int(out.stdout.split()[-1]) * 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, nargs="+", default=[4096, 100_000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--naive-repeats", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--memory-pairs", type=int, nargs="*", default=[4096, 100_000, 400_000])
    args = parser.parse_args()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {args.device}")
    print(f"{'pairs':>8} {'naive':>12} {'torch path':>12} {'default':>12} {'speed-up':>9}")
    for n in args.pairs:
        xi, xj, ei, ej = traffic_pairs(n, args.device)
        batch = (xi, xj, ei, ej)
        naive = pairs_per_second(
            lambda b=batch: naive_barrier_and_gradients(*b), n, args.naive_repeats, args.device
        )
        torch_path = pairs_per_second(
            lambda b=batch: barrier_terms(*b, BarrierConfig(backend="torch")),
            n,
            args.repeats,
            args.device,
        )
        default = pairs_per_second(lambda b=batch: barrier_terms(*b), n, args.repeats, args.device)
        print(
            f"{n:>8} {naive:>12,.0f} {torch_path:>12,.0f} {default:>12,.0f} "
            f"{default / naive:>8.0f}x"
        )
    if args.memory_pairs and args.device == "cpu":
        print("peak memory of the default path (fresh process per size): bytes per pair")
        for n in args.memory_pairs:
            grown = peak_memory_bytes(n)
            print(f"{n:>8} {grown / n:>12,.0f}   ({grown / 2**20:,.1f} MiB)")


if __name__ == "__main__":
    main()
