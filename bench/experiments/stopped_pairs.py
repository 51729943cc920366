"""Where a learned γ violates more than the even split: pairs of two stopped agents apart.

Reads a ``racbf responsibility`` CSV and prints, per agent-type pair and for all pairs, the
pairs whose agents both move slower than ``--stopped`` m/s (parked or queued: c ≈ ½ α h, so
any γ_k > c_k violates) and the others: pairs, even-split and learned violation of their
agent-constraints, learned ÷ even, mean γ, the share of the extra violations (c_k ≥ 0 >
c_k − γ_k) that falls on the stopped pairs, and the learned violation counting every value
below 0 instead of below −VIOLATION_TOLERANCE (the round-off of a stopped agent's fitted
input, where a bounded γ sits at its bound):

    racbf responsibility --model RUN --all-types --theta-max 180 --source scenarionet \\
        --path ../shared/data/scenarionet --out resp.csv
    python bench/experiments/stopped_pairs.py resp.csv
"""

from __future__ import annotations

import argparse
import csv

import numpy as np

from racbf.constraints import VIOLATION_TOLERANCE

COLUMNS = ("gamma_i", "gamma_j", "even_split_i", "even_split_j", "speed_i", "speed_j")


def read(path: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    names, values = [], []
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            names.append("-".join(sorted((row["type_i"], row["type_j"]))))
            values.append([float(row[c]) for c in COLUMNS])
    table = np.array(values, dtype=np.float64).reshape(-1, len(COLUMNS))
    return np.array(names, dtype=object), {c: table[:, k] for k, c in enumerate(COLUMNS)}


def figures(
    t: dict[str, np.ndarray], rows: np.ndarray
) -> tuple[int, float, float, float, int, float]:
    """(pairs, even %, learned %, mean γ, extra violations, learned % counting every value
    below 0) of the pairs ``rows``; a value below −VIOLATION_TOLERANCE is a violation, as in
    the held-out figures (:func:`racbf.learn.loss.violation_counts`)."""
    gamma = np.concatenate((t["gamma_i"][rows], t["gamma_j"][rows]))
    c = np.concatenate((t["even_split_i"][rows], t["even_split_j"][rows]))
    count = max(len(c), 1)
    tol = VIOLATION_TOLERANCE
    extra = int(((c >= -tol) & (c - gamma < -tol)).sum())
    mean = float(gamma.mean()) if len(gamma) else 0.0
    return (
        int(rows.sum()),
        100 * (c < -tol).sum() / count,
        100 * (c - gamma < -tol).sum() / count,
        mean,
        extra,
        100 * (c - gamma < 0).sum() / count,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv")
    parser.add_argument("--stopped", type=float, default=0.5, help="m/s (default 0.5)")
    args = parser.parse_args()
    names, t = read(args.csv)
    stopped = (np.abs(t["speed_i"]) < args.stopped) & (np.abs(t["speed_j"]) < args.stopped)
    print(
        "| type pair | agents | pairs | even % | learned % | learned ÷ even | mean γ | "
        "share of the extra violations | learned % below 0 |\n|---|---|---|---|---|---|---|---|---|"
    )
    for name in ["all", *sorted(set(names.tolist()))]:
        group = np.ones(len(names), bool) if name == "all" else names == name
        parts = {"both stopped": group & stopped, "moving": group & ~stopped}
        extra_total = sum(figures(t, rows)[4] for rows in parts.values())
        for label, rows in parts.items():
            pairs, even, learned, mean, extra, strict = figures(t, rows)
            ratio = f"{learned / even:.2f}" if even > 0 else "n/a"
            share = f"{100 * extra / extra_total:.1f} %" if extra_total else "n/a"
            print(
                f"| {name} | {label} | {pairs:,} | {even:.2f} | {learned:.2f} | {ratio} | "
                f"{mean:.3f} | {share} | {strict:.2f} |"
            )


if __name__ == "__main__":
    main()
