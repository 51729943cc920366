"""Benchmark: the batched filter's row groups and whole call, against a baseline commit.

    python bench/rows.py [--baseline 8ae2b65] [--batch 256] [--rounds 2] [--repeats 200]

Each round runs the baseline commit's ``src`` (extracted with ``git archive``) and the working
tree's, one after the other, each in a fresh process on the same inputs: bench/filter.py's
traffic (``--batch`` agents × 8 neighbours) through :func:`racbf.control.rows.row_groups`
(kink rows on) and through the default :class:`racbf.control.SafetyFilter`, medians over
``--repeats`` calls, as agents/s. Both sides also dump the row groups of that traffic and of
random scenes (far, near, touching and overlapping boxes, headings at and near kinks, speeds 0;
every mode, with and without ``heading_margin``) and the packed kernel rows of random pairs;
the script prints whether every array is identical (``np.array_equal``), and max |Δ| where not.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

CHILD = r"""
import statistics, sys, time
import numpy as np, torch
torch.set_num_threads(1)
sys.path.insert(0, sys.argv[1])
from filter import traffic
from racbf.barrier_kernel import barrier_terms_packed
from racbf.control import FilterConfig, SafetyFilter
from racbf.control.rows import row_groups

batch, repeats, dump = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]


def random_pairs(n, seed):
    r = np.random.default_rng(seed)
    xi, xj = np.zeros((n, 4)), np.zeros((n, 4))
    dist = np.choose(r.integers(0, 4, n), [r.uniform(0, s, n) for s in (40.0, 8.0, 3.0, 0.5)])
    bearing = r.uniform(-np.pi, np.pi, n)
    xi[:, :2] = r.uniform(-50.0, 50.0, (n, 2))
    xj[:, 0] = xi[:, 0] + dist * np.cos(bearing)
    xj[:, 1] = xi[:, 1] + dist * np.sin(bearing)
    for x in (xi, xj):
        x[:, 2] = np.where(r.random(n) < 0.2, 0.0, r.uniform(0.0, 20.0, n))
        x[:, 3] = r.uniform(-np.pi, np.pi, n)
    q, quarter = r.random(n), 0.5 * np.pi * r.integers(-4, 5, n)
    xj[:, 3] = np.where(q < 0.2, xi[:, 3] + quarter, xj[:, 3])  # at a kink
    near = (q >= 0.2) & (q < 0.4)
    xj[:, 3] = np.where(near, xi[:, 3] + quarter + r.normal(0.0, 0.05, n), xj[:, 3])
    aligned = (q >= 0.4) & (q < 0.45)
    xi[:, 3] = np.where(aligned, 0.0, xi[:, 3])
    xj[:, 3] = np.where(aligned, quarter, xj[:, 3])
    ei = np.stack((r.uniform(3.0, 6.0, n), r.uniform(1.5, 2.2, n)), -1)
    other = np.stack((r.uniform(3.0, 6.0, n), r.uniform(1.5, 2.2, n)), -1)
    ej = np.where(r.random((n, 1)) < 0.3, ei, other)
    return xi, xj, ei, ej


out = {}
configs = {
    "even_split": (FilterConfig(), False),
    "heading_margin": (FilterConfig(heading_margin=0.08), False),
    "worst_case": (FilterConfig(mode="worst_case"), False),
    "learned": (FilterConfig(mode="learned"), True),
}
for seed in range(3):
    xi, xj, ei, ej = random_pairs(20000, seed)
    out[f"pairs{seed}"] = barrier_terms_packed(xi, xj, ei, ej, 100, 0.01, 0.4, 20.0, 5.0)
    b, n = 500, 8
    scene = (xi[:b], ei[:b], xj[: b * n].reshape(b, n, 4), ej[: b * n].reshape(b, n, 2))
    mask = np.random.default_rng(seed).random((b, n)) < 0.8
    for name, (cfg, learned) in configs.items():
        gamma = np.random.default_rng(seed).random((b, n)) if learned else None
        for g, group in enumerate(row_groups(*scene, mask, cfg, gamma)):
            for field in group._fields:
                out[f"scene{seed}/{name}/{g}/{field}"] = getattr(group, field)
states, ext, nbr, nbr_ext, mask, u_des = (
    np.ascontiguousarray(t.numpy()) for t in traffic(batch, 8, seed=1)
)
cfg = FilterConfig()
for g, group in enumerate(row_groups(states, ext, nbr, nbr_ext, mask, cfg, None)):
    for field in group._fields:
        out[f"traffic/{g}/{field}"] = getattr(group, field)
np.savez(dump, **out)


def median_s(fn):
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


filt = SafetyFilter(cfg)
rows_s = median_s(lambda: row_groups(states, ext, nbr, nbr_ext, mask, cfg, None))
filter_s = median_s(lambda: filt(states, ext, nbr, nbr_ext, mask, u_des))
print(batch / rows_s, batch / filter_s)
"""


def baseline_source(commit: str, into: Path) -> Path:
    """The commit's ``src`` tree extracted under ``into``; returns the ``src`` path."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", commit, "src"], check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into / "src"


def run_side(src: Path, batch: int, repeats: int, dump: Path) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, "-c", CHILD, str(HERE), str(batch), str(repeats), str(dump)]
    done = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
    rows, whole = (float(x) for x in done.stdout.split()[-2:])
    return rows, whole


def compare(base: Path, new: Path) -> list[str]:
    """Lines naming every array that differs between the two dumps (empty: all identical)."""
    a, b = np.load(base), np.load(new)
    lines = [f"only in one side: {name}" for name in sorted(set(a.files) ^ set(b.files))]
    for name in sorted(set(a.files) & set(b.files)):
        x, y = a[name], b[name]
        if x.shape != y.shape or x.dtype != y.dtype:
            lines.append(f"{name}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}")
        elif not np.array_equal(x, y):
            lines.append(f"{name}: max |Δ| {np.max(np.abs(x.astype(float) - y)):.3g}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="8ae2b65")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base_src = baseline_source(args.baseline, Path(tmp))
        sides = {f"baseline {args.baseline}": base_src, "working tree": ROOT / "src"}
        print(f"batched: {args.batch} agents × 8 neighbours, agents/s (median of {args.repeats})")
        print(f"{'round':>5} {'side':24s} {'row_groups':>12s} {'filter':>12s}")
        dumps = {}
        for r in range(args.rounds):
            for k, (name, src) in enumerate(sides.items()):
                dumps[name] = Path(tmp) / f"side{k}_round{r}.npz"
                rows, whole = run_side(src, args.batch, args.repeats, dumps[name])
                print(f"{r:>5} {name:24s} {rows:12.0f} {whole:12.0f}")
        differ = compare(*dumps.values())
        print("outputs identical" if not differ else "outputs differ:\n  " + "\n  ".join(differ))


if __name__ == "__main__":
    main()
