"""Learned γ on a log: Table 1's violation rates and who carries more in car following (Fig. 3).

For every pair and step of the log (``racbf.data.pairs`` defaults, θ_max = 100°, 30 m):
the shares of agent-constraints < 0 with the learned γ (eq. 8), the even split (γ ≡ 0) and the
worst case (eq. 6); and, over car-following samples, the share where the follower's γ exceeds the
leader's. Car following (:func:`racbf.learn.heldout.following_roles`, as training reports it):
headings within 20°, the leader 0-30 m ahead of the follower along the follower's heading and
within 2 m of its centre line, and the follower moving (v > 1 m/s).

    python bench/experiments/car_following.py --model RUN --source av2 --path P
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from racbf.data import load_scenes, pairs
from racbf.learn.annotate import SceneGamma, annotate
from racbf.learn.deploy import load_gamma_model
from racbf.learn.heldout import following_roles as heldout_roles
from racbf.learn.model import ModelConfig, relative_features


def following_roles(scene, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(is car following ``[P]``, i is the follower ``[P]``) for pair rows (i, j, t), by the
    definition training reports (:func:`racbf.learn.heldout.following_roles`)."""
    x = torch.as_tensor(scene.states)
    x_i, x_j = x[rows[:, 0], rows[:, 2]], x[rows[:, 1], rows[:, 2]]
    unit = ModelConfig(position_scale=1.0, speed_scale=1.0)
    following, i_follows = heldout_roles(
        relative_features(x_i, x_j, unit), relative_features(x_j, x_i, unit), unit
    )
    return following.numpy(), i_follows.numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--source", required=True)
    parser.add_argument("--path", required=True)
    args = parser.parse_args()
    predictor = SceneGamma(load_gamma_model(args.model))
    counts = {"learned": 0, "even_split": 0, "worst_case": 0, "constraints": 0}
    following = follower_more = 0
    for scene in load_scenes(args.source, args.path):
        rows = pairs(scene)
        table = annotate(predictor, scene, rows)
        for name, column in (
            ("learned", "constraint"),
            ("even_split", "even_split"),
            ("worst_case", "worst_case"),
        ):
            counts[name] += int((table[f"{column}_i"] < 0).sum() + (table[f"{column}_j"] < 0).sum())
        counts["constraints"] += 2 * len(rows)
        is_following, i_follows = following_roles(scene, rows)
        g_follow = np.where(i_follows, table["gamma_i"], table["gamma_j"])
        g_lead = np.where(i_follows, table["gamma_j"], table["gamma_i"])
        following += int(is_following.sum())
        follower_more += int((g_follow > g_lead)[is_following].sum())
    n = max(counts["constraints"], 1)
    print(f"{counts['constraints']} agent-constraints ({counts['constraints'] // 2} pair samples)")
    for name in ("worst_case", "even_split", "learned"):
        print(f"violation {name:10s} {100 * counts[name] / n:6.2f} %")
    share = 100 * follower_more / max(following, 1)
    print(f"car following: {following} samples, follower γ > leader γ in {share:.1f} %")


if __name__ == "__main__":
    main()
