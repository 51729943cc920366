"""Identifiability of γ: learn it back from QP demonstrators with a known γ* (paper Sec. IV).

Demonstrators solve the RA-CBF QP (eq. 9, Q = ‖u − u_des‖², random desired inputs) under
γ*(i, x) = g0 + A tanh(d/ℓ) (the car behind carries more, :mod:`racbf.learn.identifiability`).
A state-only γ network is trained on (x, u) alone with each loss/pair-output variant, and scored
on fresh demonstrations where a constraint was active: sign agreement of γ_i − γ_j with
γ*_i − γ*_j, correlations, mean |γ − γ*|, the held-out violation rate, and the share of pairs with
Σγ < 0 on an out-of-distribution probe (gaps 0-60 m, speeds 0-30 m/s, any heading).

    python bench/experiments/identifiability.py [--epochs 30] [--seeds 0 1] [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from racbf.data.pairs import pairs
from racbf.data.scene import Scene
from racbf.learn.annotate import SceneGamma
from racbf.learn.config import TrainConfig
from racbf.learn.deploy import load_gamma_model
from racbf.learn.identifiability import DemoConfig, demonstration_scenes, evaluate_recovery
from racbf.learn.loss import LossConfig
from racbf.learn.model import ModelConfig

VARIANTS = {  # name: (pair_output, lambda0, constraint_slope, sum_slope, lambda3)
    "projected hinge λ0=0": ("projected", 0.0, 0.0, 0.0, 0.01),
    "penalty   hinge λ0=0": ("penalty", 0.0, 0.0, 0.0, 0.01),
    "projected leaky λ0=0": ("projected", 0.0, 0.1, 0.01, 0.01),
    "penalty   leaky λ0=0": ("penalty", 0.0, 0.1, 0.01, 0.01),
    "projected hinge λ0=0.01": ("projected", 0.01, 0.0, 0.0, 0.01),
    "penalty   hinge λ0=0.01": ("penalty", 0.01, 0.0, 0.0, 0.01),
    "projected hinge λ0=1": ("projected", 1.0, 0.0, 0.0, 0.01),
    "penalty   hinge λ0=1 (paper)": ("penalty", 1.0, 0.0, 0.0, 0.01),
    "penalty   leaky λ0=1": ("penalty", 1.0, 0.1, 0.01, 0.01),
    "projected hinge λ0=0 λ3=0": ("projected", 0.0, 0.0, 0.0, 0.0),
}


def probe_scene(n: int = 4000, seed: int = 123) -> Scene:
    """Random pair states well outside the demonstrations' distribution (one pair per step)."""
    rng = np.random.default_rng(seed)
    states = np.zeros((2, n, 4))
    states[1, :, 0] = rng.uniform(-60, 60, n)
    states[1, :, 1] = rng.uniform(-15, 15, n)
    states[:, :, 2] = rng.uniform(0, 30, (2, n))
    states[:, :, 3] = rng.uniform(-np.pi, np.pi, (2, n))
    return Scene(
        "probe",
        0.1,
        np.arange(n) * 0.1,
        ["0", "1"],
        ["vehicle"] * 2,
        np.tile([4.5, 1.9], (2, 1)),
        states,
        np.zeros((2, n, 2)),
        np.ones((2, n), bool),
    )


def run_variant(
    name: str,
    train: list[Scene],
    test: list[Scene],
    demo: DemoConfig,
    epochs: int,
    seed: int,
    workdir: Path,
) -> dict:
    from racbf.learn.train import fit

    pair_output, lambda0, c_slope, s_slope, lambda3 = VARIANTS[name]
    config = TrainConfig(
        model=ModelConfig(encoder="none", pair_output=pair_output, lane_features=False),
        loss=LossConfig(
            lambda0=lambda0,
            constraint_slope=c_slope,
            sum_slope=s_slope,
            lambda3=lambda3,
            alpha=demo.alpha,
        ),
        epochs=epochs,
        steps_per_batch=64,
        seed=seed,
    )
    run = workdir / f"{abs(hash((name, seed)))}"
    started = time.perf_counter()
    metrics = fit(train, [pairs(s) for s in train], run, config, progress=False)
    seconds = time.perf_counter() - started
    predictor = SceneGamma(load_gamma_model(run))
    rec = evaluate_recovery(predictor, test, demo)
    probe = probe_scene()
    g_i, g_j = predictor(
        probe, np.arange(probe.num_steps), np.zeros(probe.num_steps), np.ones(probe.num_steps)
    )
    return {
        "sign": rec.sign_agreement,
        "sign_both": rec.sign_agreement_both,
        "r_diff": rec.difference_correlation,
        "r_gamma": rec.gamma_correlation,
        "mae": rec.mean_abs_error,
        "pairs": rec.pairs,
        "val_violation": metrics["validation_constraint_violation"]["learned"],
        "even_split": metrics["validation_constraint_violation"]["even_split"],
        "probe_sum_negative": float((g_i + g_j < 0).double().mean()),
        "seconds": seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--scenes", type=int, default=8, help="training scenes of 500 steps")
    parser.add_argument("--quick", action="store_true", help="two variants, one seed")
    args = parser.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    names = list(VARIANTS)[:2] if args.quick else list(VARIANTS)
    seeds = args.seeds[:1] if args.quick else args.seeds
    print(f"{'variant':30s} seed  sign  both  r_diff r_gamma  mae   val_viol even  probeΣ<0  s")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            demo = DemoConfig(scenes=args.scenes, steps=500, seed=seed)
            train = demonstration_scenes(demo)
            test = demonstration_scenes(replace(demo, seed=1000 + seed, scenes=4))
            for name in names:
                r = run_variant(name, train, test, demo, args.epochs, seed, Path(tmp))
                print(
                    f"{name:30s} {seed:4d} {r['sign']:.3f} {r['sign_both']:.3f} "
                    f"{r['r_diff']:6.3f} {r['r_gamma']:7.3f} {r['mae']:.3f} "
                    f"{r['val_violation']:7.3f} {r['even_split']:.3f} "
                    f"{r['probe_sum_negative']:8.3f} {r['seconds']:5.1f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
