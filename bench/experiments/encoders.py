"""Does an image encoder earn its place on real data? State-only vs the small CNN vs
the paper's ResNet-18 preset, trained and held out on the same subset of the real corpus.

ResNet-18 on the paper's 224 px raster trains at ~20 pairs/s on 2 CPU cores (``bench/train.py``),
so on CPU the comparison runs on a subset: every ``--step-stride``-th step of every prepared
window (default 40: steps 0, 40 and 80 of a 10 s window) of every ``--scene-every``-th
window, for ``--epochs`` epochs. Every
configuration gets the same samples and the same held-out recordings (``fit``'s split depends
on the seed and the recordings only), so the rows differ only in the model. Configurations:

- ``state-only + lanes`` (the default of ``racbf train``);
- ``small CNN + lanes`` (the default with ``model: {encoder: small_cnn}``);
- ``state-only, paper features, λ3 0.01`` (the paper preset with ``encoder: none``);
- ``ResNet-18, paper preset`` (:meth:`racbf.learn.config.TrainConfig.paper`: 224 px, 0.5 m/px,
  the paper's state features, λ3 0.01; ImageNet weights are never downloaded, so it starts
  from a random initialisation).

Prints, per configuration: wall time, held-out learned ÷ even-split violation, worst case,
follower γ > leader γ in car-following samples, Σγ ≥ 0, mean γ.

    python bench/experiments/encoders.py --data real_sn --data real_cr --data real_av2 \\
        [--step-stride 40] [--scene-every 1] [--epochs 2] [--only resnet18] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from racbf.cli.learn import load_datasets
from racbf.learn.config import TrainConfig
from racbf.learn.train import fit


def configurations(stride: int, epochs: int) -> dict[str, TrainConfig]:
    base = TrainConfig(step_stride=stride, epochs=epochs)
    paper = replace(TrainConfig.paper(), step_stride=stride, epochs=epochs)
    return {
        "none": base,
        "small_cnn": replace(base, model=replace(base.model, encoder="small_cnn")),
        "paper_state_only": replace(paper, model=replace(paper.model, encoder="none")),
        "resnet18": paper,
    }


NAMES = {
    "none": "state-only + lanes (default)",
    "small_cnn": "small CNN + lanes",
    "paper_state_only": "state-only, paper features, λ3 0.01",
    "resnet18": "ResNet-18, paper preset",
}


def pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", required=True, type=Path)
    parser.add_argument("--step-stride", type=int, default=40)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--scene-every", type=int, default=1, help="keep every k-th window only")
    parser.add_argument("--only", action="append", choices=sorted(NAMES), help="run only these")
    parser.add_argument("--out", type=Path, help="keep the runs here (default: a temp dir)")
    args = parser.parse_args()
    scenes, rows, sources, recordings = (x[:: args.scene_every] for x in load_datasets(args.data))
    root = args.out or Path(tempfile.mkdtemp(prefix="encoders_"))
    print(
        f"{len(scenes)} windows (every {args.scene_every}), every {args.step_stride}th step, "
        f"{args.epochs} epochs; "
        f"runs in {root}\n"
    )
    print(
        "| configuration | wall | held-out pairs | learned ÷ even | worst case % | "
        "follower γ > leader γ | Σγ ≥ 0 | mean γ |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for key, config in configurations(args.step_stride, args.epochs).items():
        if args.only and key not in args.only:
            continue
        start = time.perf_counter()
        metrics = fit(
            scenes,
            rows,
            root / key,
            config,
            progress=False,
            sources=sources,
            recordings=recordings,
        )
        assert metrics is not None
        seconds = time.perf_counter() - start
        fig = metrics["validation_overall"]
        ratio = fig["learned_over_even"]
        cf = fig["car_following"]
        print(
            f"| {NAMES[key]} | {seconds:.0f} s | {fig['pairs']:,} | "
            f"{'n/a' if ratio is None else f'{ratio:.2f}'} | "
            f"{100 * fig['violation']['worst_case']:.2f} | {pct(cf['follower_more'])} of "
            f"{cf['samples']:,} | {pct(1 - fig['sum_gamma_negative'])} | "
            f"{metrics['validation_mean_gamma']:.3f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
