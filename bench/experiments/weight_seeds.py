"""How much γ depends on its initial weights: the same held-out split and data order, other
initial weights (``TrainConfig.weight_seed``).

Trains the data's preset (``racbf train`` without ``--config``: :func:`racbf.learn.config.preset_for`)
or ``--config`` once per weight seed on the prepared datasets and prints, per run, the mean
held-out γ and, overall and for each agent-type pair with ≥ 500 held-out pairs, learned ÷
even-split violation and the share of car-following samples (≥ 200 of them) where the
follower's γ is the larger:

    python bench/experiments/weight_seeds.py --data all_sn --data all_cr --data all_av2 \\
        --weight-seeds 0 1 2 3 [--config FILE] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from racbf.data.prepared import read_summary
from racbf.learn.config import load_train_config, preset_for
from racbf.learn.train import fit_prepared

#: a type pair gets its own column from this many held-out pairs on
MIN_TYPE_PAIRS = 500
#: the follower share is printed from this many car-following samples on
MIN_FOLLOWING = 200


def cell(fig: dict) -> str:
    ratio, following = fig["learned_over_even"], fig["car_following"]
    text = "n/a" if ratio is None else f"{ratio:.2f}"
    if following["samples"] >= MIN_FOLLOWING and following["follower_more"] is not None:
        text += f", {100 * following['follower_more']:.1f} %"
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", required=True, type=Path)
    parser.add_argument("--weight-seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--config", type=Path, help="YAML TrainConfig (default: the preset)")
    parser.add_argument("--out", type=Path, help="keep the runs here (default: a temp dir)")
    args = parser.parse_args()
    config = (
        load_train_config(args.config)
        if args.config
        else preset_for([read_summary(d).get("pairs_options") or {} for d in args.data])
    )
    root = args.out or Path(tempfile.mkdtemp(prefix="weight_seeds_"))
    print(f"seed {config.seed}, epochs {config.epochs}, λ0 {config.loss.lambda0}, runs in {root}\n")
    results = []
    for weight_seed in args.weight_seeds:
        run = root / f"weights_{weight_seed}"
        started = time.perf_counter()
        metrics = fit_prepared(
            args.data, run, dataclasses.replace(config, weight_seed=weight_seed), progress=False
        )
        assert metrics is not None  # one process
        results.append((weight_seed, metrics, time.perf_counter() - started))
    pairs = sorted(
        {
            name
            for _, metrics, _ in results
            for name, fig in metrics["validation_per_type_pair"].items()
            if fig["pairs"] >= MIN_TYPE_PAIRS
        }
    )
    print(
        "| weight seed | mean γ | overall | "
        + " | ".join(pairs)
        + " | training s |\n|"
        + "---|" * (len(pairs) + 4)
    )
    for weight_seed, metrics, seconds in results:
        per_pair = metrics["validation_per_type_pair"]
        cells = [cell(per_pair[p]) if p in per_pair else "–" for p in pairs]
        print(
            f"| {weight_seed} | {metrics['validation_mean_gamma']:.3f} | "
            f"{cell(metrics['validation_overall'])} | " + " | ".join(cells) + f" | {seconds:.0f} |"
        )


if __name__ == "__main__":
    main()
