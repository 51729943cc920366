"""Leave-one-source-out: does a γ learned on real data hold the paper's claims on a source it
never saw?

For each prepared dataset S given (``racbf data prepare``; its source is its summary.json's
``"source"``), train on all the others (``racbf.learn.train.fit``, whose own validation split
holds out recordings) and score every pair of S (:func:`racbf.learn.train.evaluate_run`). Prints
one row per left-out source, the issue's goals in the header:

    learned ÷ even-split violation ≤ 1.25 · worst case > both · follower γ > leader γ ≥ 70 % ·
    Σγ ≥ 0 on ≥ 99 % of pairs

    python bench/experiments/real_generalisation.py --data /tmp/real_sn --data /tmp/real_cr \\
        --data /tmp/real_av2 [--config state_only.yaml] [--epochs 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from racbf.data.prepared import load_prepared, load_prepared_pairs, read_summary
from racbf.learn.config import load_train_config, preset_for
from racbf.learn.train import evaluate_run, fit

#: a type pair of the left-out source gets its own row from this many pairs on
MIN_TYPE_PAIRS = 500


def row(name: str, fig: dict) -> str:
    v, cf = fig["violation"], fig["car_following"]
    ratio = fig["learned_over_even"]
    follow = cf["follower_more"]
    return (
        f"| {name} | {fig['pairs']} | {100 * v['learned']:.2f} | {100 * v['even_split']:.2f} | "
        f"{'n/a' if ratio is None else f'{ratio:.2f}'} | {100 * v['worst_case']:.2f} | "
        f"{'n/a' if follow is None else f'{100 * follow:.1f}'} ({cf['samples']}) | "
        f"{100 * (1 - fig['sum_gamma_negative']):.2f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", required=True, type=Path)
    parser.add_argument(
        "--config",
        type=Path,
        help="YAML TrainConfig (default: racbf train's, racbf.learn.config.preset_for the data)",
    )
    parser.add_argument("--epochs", type=int, help="overrides the config's epochs")
    parser.add_argument("--out", type=Path, help="keep the runs here (default: a temp dir)")
    args = parser.parse_args()
    if len(args.data) < 2:
        parser.error("give at least two --data (one is left out at a time)")
    config = (
        load_train_config(args.config)
        if args.config
        else preset_for([read_summary(d).get("pairs_options") or {} for d in args.data])
    )
    datasets = []
    for d in args.data:
        scenes = load_prepared(d)
        datasets.append((str(read_summary(d)["source"]), scenes, load_prepared_pairs(d)))
    root = args.out or Path(tempfile.mkdtemp(prefix="lsoo_"))
    print(
        f"encoder {config.model.encoder}, epochs {args.epochs or config.epochs}, runs in {root}\n"
    )
    print(
        "| left out | pairs | learned % | even split % | learned ÷ even (≤ 1.25) | "
        "worst case % | follower γ > leader γ % (samples; ≥ 70) | Σγ ≥ 0 % (≥ 99) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    results = {}
    for k, (name, test_scenes, test_rows) in enumerate(datasets):
        train = [d for m, d in enumerate(datasets) if m != k]
        scenes = [s for _, sc, _ in train for s in sc]
        rows = [r for _, _, rr in train for r in rr]
        sources = [src for src, sc, _ in train for _ in sc]
        run = root / f"without_{name}"
        started = time.perf_counter()
        fit(scenes, rows, run, config, epochs=args.epochs, progress=False, sources=sources)
        seconds = time.perf_counter() - started
        figures = evaluate_run(run, test_scenes, test_rows, [name] * len(test_scenes))
        fig = figures["overall"]
        results[name] = {**fig, "train_seconds": seconds, "per_type_pair": {}}
        print(row(name, fig), flush=True)
        for pair, pair_fig in figures["per_type_pair"].items():
            results[name]["per_type_pair"][pair] = pair_fig
            if len(figures["per_type_pair"]) > 1 and pair_fig["pairs"] >= MIN_TYPE_PAIRS:
                print(row(f"{name}: {pair}", pair_fig), flush=True)
    (root / "leave_one_source_out.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
