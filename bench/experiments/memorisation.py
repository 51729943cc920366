"""Why did a γ trained on one 15 s AV2 log give the *leader* the larger share?

Two explanations are tested, on the shared AV2 data:

1. **The encoder memorises the one map it saw.** Then the trained γ should do well on a new
   stretch of time on the *same* map (the log's held-out last 20 %) and badly on maps it never
   saw (the motion-forecasting scenario, the Miami log). The script trains the small CNN and
   the state-only model on the first 80 % of the sensor log and prints learned ÷ even-split
   violation and the follower-over-leader share on each of the three test sets.
2. **The loss fits γ to the data's own envelope.** The loss pushes γ_k up to the constraint
   value c_k of the demonstration (γ_k ≤ c_k is what "not violated" means), so a γ that fits
   tightly orders the pair as c does. The script prints, for the car-following samples of
   each set, the share where the follower's c exceeds the leader's: the ordering a γ = c fit
   would give, with no network involved.

    python bench/experiments/memorisation.py [--epochs 20] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from racbf.data import load_scenes, pairs
from racbf.learn.config import TrainConfig
from racbf.learn.dataset import build_samples
from racbf.learn.heldout import following_roles
from racbf.learn.model import ModelConfig
from racbf.learn.train import evaluate_run, fit

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2"
SETS = {
    "same map, later 20 %": None,  # the sensor log's own validation split
    "unseen map (motion forecasting)": SHARED / "motion_forecasting",
    "unseen city (Miami log)": SHARED / "scenario_mining",
}


def c_ordering(scenes, rows) -> tuple[float | None, int]:
    """Share of car-following samples whose follower has the larger even-split value c."""
    model = ModelConfig()
    s = build_samples(scenes, rows, model)
    following, i_follows = following_roles(s.features_i, s.features_j, model)
    c_follow = torch.where(i_follows, s.c_i, s.c_j)[following]
    c_lead = torch.where(i_follows, s.c_j, s.c_i)[following]
    n = int(following.sum())
    return (float((c_follow > c_lead).float().mean()) if n else None), n


def fmt(x: float | None, pct: bool = True) -> str:
    return "n/a" if x is None else (f"{100 * x:.1f} %" if pct else f"{x:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--out", type=Path, help="keep the runs here (default: a temp dir)")
    args = parser.parse_args()
    if not SHARED.exists():
        raise SystemExit(f"needs the shared AV2 data at {SHARED}")
    train_scene = load_scenes("av2", str(SHARED / "sensor"), window_s=0)
    train_rows = [pairs(s) for s in train_scene]
    tests = {name: load_scenes("av2", str(path), window_s=0) for name, path in SETS.items() if path}
    root = args.out or Path(tempfile.mkdtemp(prefix="memorisation_"))
    print(f"train: AV2 sensor log, first 80 % ({sum(map(len, train_rows))} pairs); runs in {root}")
    # the later 20 %: the validation side of fit's time split of a single recording
    steps = torch.as_tensor(train_rows[0][:, 2], dtype=torch.float64)
    cut = float(steps.min() + 0.8 * (steps.max() - steps.min()))
    later = [r[r[:, 2] > cut] for r in train_rows]
    c_val, _ = c_ordering(train_scene, later)
    c_train, n_train = c_ordering(train_scene, [r[r[:, 2] <= cut] for r in train_rows])
    print(
        f"training data (first 80 %): follower c > leader c in {fmt(c_train)} of {n_train} samples\n"
    )
    print("| model | test set | learned ÷ even | follower γ > leader γ | follower c > leader c |")
    print("|---|---|---|---|---|")
    for encoder in ("small_cnn", "none"):
        config = TrainConfig(model=ModelConfig(encoder=encoder), epochs=args.epochs)
        run = root / encoder
        start = time.perf_counter()
        metrics = fit(train_scene, train_rows, run, config, progress=False)
        assert metrics is not None
        seconds = time.perf_counter() - start
        for name, scenes in [(next(iter(SETS)), None), *tests.items()]:
            if scenes is None:  # the run's own held-out later stretch of the training log
                fig = metrics["validation_overall"]
                c_share = c_val
            else:
                rows = [pairs(s) for s in scenes]
                fig = evaluate_run(run, scenes, rows)["overall"]
                c_share, _ = c_ordering(scenes, rows)
            cf = fig["car_following"]
            print(
                f"| {encoder} ({seconds:.0f} s) | {name} | {fmt(fig['learned_over_even'], False)} "
                f"| {fmt(cf['follower_more'])} of {cf['samples']} | {fmt(c_share)} |"
            )


if __name__ == "__main__":
    main()
