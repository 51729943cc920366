"""Why γ trained on every road user at any heading is unstable: the labels, per class.

Reads corpora prepared with ``racbf data prepare --all-types --theta-max 180`` and prints, per
agent-type pair and, for vehicle pairs, per relative-heading bin (every ``--step-stride``-th
step, as training sees them):

* the share of the samples and of the constraint hinge at γ = 0 (Σ[−c_k]₊, what the loss
  weighs first), the even-split and worst-case violation rates;
* quantiles of c_k and the share of samples whose barrier is saturated (h ≥ 0.9 S: nothing
  near within the horizon);
* per agent type, the share of fitted inputs outside the car input box 𝒰 the worst case
  assumes, and of agent-constraints that no input in 𝒰 satisfies;
* the crossing samples (:func:`racbf.learn.heldout.crossing_roles`) and the car-following samples
  (:func:`racbf.learn.heldout.following_roles`) with the data's own ordering of c.

    python bench/experiments/every_user_diagnosis.py --data /tmp/all_sn --data /tmp/all_cr \\
        --data /tmp/all_av2
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from racbf.barrier import BarrierConfig, barrier_terms
from racbf.constraints import InputBounds
from racbf.data.prepared import load_prepared, load_prepared_pairs
from racbf.learn.dataset import build_samples
from racbf.learn.heldout import crossing_roles, following_roles, type_pair
from racbf.learn.model import ModelConfig
from racbf.learn.train import strided

HEADING_BINS = ((0.0, 20.0), (20.0, 100.0), (100.0, 160.0), (160.0, 180.0))


def quantiles(values: np.ndarray) -> str:
    if len(values) == 0:
        return "n/a"
    q = np.quantile(values, (0.05, 0.5, 0.95))
    return " / ".join(f"{v:.2f}" for v in q)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", required=True)
    parser.add_argument("--step-stride", type=int, default=5)
    args = parser.parse_args()
    started = time.perf_counter()
    scenes, rows = [], []
    for d in args.data:
        scenes += load_prepared(d)
        rows += [strided(r, args.step_stride) for r in load_prepared_pairs(d)]
    model = ModelConfig(lane_features=False)
    samples = build_samples(scenes, rows, model)
    types = np.array(
        [
            type_pair(scenes[s].agent_types[i], scenes[s].agent_types[j])
            for s, i, j in zip(
                samples.scene.tolist(), samples.agent_i.tolist(), samples.agent_j.tolist()
            )
        ]
    )
    type_i = np.array(
        [scenes[s].agent_types[i] for s, i in zip(samples.scene.tolist(), samples.agent_i.tolist())]
    )
    type_j = np.array(
        [scenes[s].agent_types[j] for s, j in zip(samples.scene.tolist(), samples.agent_j.tolist())]
    )
    rel = samples.features_i[:, 4:6].double().numpy()
    dtheta = np.degrees(np.abs(np.arctan2(rel[:, 0], rel[:, 1])))
    c = torch.stack((samples.c_i, samples.c_j), 1).double().numpy()
    worst = torch.stack((samples.worst_i, samples.worst_j), 1).double().numpy()
    h = samples.h.double().numpy()
    hinge = np.clip(-c, 0, None).sum(1)
    saturated = h >= 0.9 * BarrierConfig().saturation
    print(f"{len(samples)} pair samples, {time.perf_counter() - started:.0f} s to build\n")
    print(
        "| group | samples | share of samples | share of Σ[−c]₊ | even % | worst % "
        "| c q05 / q50 / q95 | h saturated |"
    )
    print("|---|---|---|---|---|---|---|---|")
    groups = [(t, types == t) for t in sorted(set(types.tolist()))]
    vv = types == "vehicle-vehicle"
    groups += [
        (f"vehicle-vehicle {lo:.0f}–{hi:.0f}°", vv & (dtheta >= lo) & (dtheta <= hi))
        for lo, hi in HEADING_BINS
    ]
    for name, mask in groups:
        n = int(mask.sum())
        print(
            f"| {name} | {n} | {100 * n / len(samples):.1f} % | "
            f"{100 * hinge[mask].sum() / max(hinge.sum(), 1e-12):.1f} % | "
            f"{100 * (c[mask] < 0).mean():.2f} | {100 * (worst[mask] < 0).mean():.2f} | "
            f"{quantiles(c[mask].ravel())} | {100 * saturated[mask].mean():.1f} % |"
        )
    print("\nPer agent type: fitted inputs outside the car box 𝒰 (|a| ≤ 9, |ω| ≤ π/4), and")
    print("agent-constraints c_k < 0 that no input in 𝒰 can satisfy")
    print("| agent type | agent-constraints | u outside 𝒰 | |ω| > π/4 | infeasible in 𝒰 |")
    print("|---|---|---|---|---|")
    bounds = InputBounds()
    states = [torch.as_tensor(s.states, dtype=torch.float64) for s in scenes]
    inputs = [torch.as_tensor(s.inputs, dtype=torch.float64) for s in scenes]
    extents = [torch.as_tensor(s.extents, dtype=torch.float64) for s in scenes]
    scene_idx = samples.scene.numpy()
    u_all = np.zeros((len(samples), 2, 2))
    lg_all = np.zeros((len(samples), 2, 2))
    offset_all = np.zeros((len(samples), 2))
    for s in np.unique(scene_idx):
        k = np.flatnonzero(scene_idx == s)
        i, j, t = samples.agent_i[k], samples.agent_j[k], samples.t[k]
        terms = barrier_terms(
            states[s][i, t], states[s][j, t], extents[s][i], extents[s][j], BarrierConfig()
        )
        swapped = terms.swapped()
        for col, (tm, agent) in enumerate(((terms, i), (swapped, j))):
            lg_all[k, col] = tm.lg_i_h.numpy()
            u_all[k, col] = inputs[s][agent, t].numpy()
            offset_all[k, col] = (0.5 * (0.5 * tm.h + tm.lf_h)).numpy()
    lo = np.array((bounds.accel[0], bounds.yaw_rate[0]))
    hi = np.array((bounds.accel[1], bounds.yaw_rate[1]))
    best = np.maximum(lg_all * lo, lg_all * hi).sum(-1) + offset_all  # max over 𝒰 of c_k
    outside = ((u_all < lo) | (u_all > hi)).any(-1)
    yaw = np.abs(u_all[..., 1]) > hi[1]
    agent_type = np.stack((type_i, type_j), 1)
    for name in ("vehicle", "pedestrian", "cyclist", "other"):
        m = agent_type == name
        if not m.any():
            continue
        print(
            f"| {name} | {int(m.sum())} | {100 * outside[m].mean():.1f} % | "
            f"{100 * yaw[m].mean():.1f} % | {100 * (best[m] < 0).mean():.2f} % |"
        )
    following, i_follows = following_roles(samples.features_i, samples.features_j, model)
    following = following.numpy()
    i_follows = i_follows.numpy()
    print("\nCar following (heading difference ≤ 20°, the other ahead ≤ 30 m, ≤ 2 m aside):")
    for name in sorted(set(types[following].tolist())):
        m = following & (types == name)
        c_follow = np.where(i_follows[m], c[m, 0], c[m, 1])
        c_lead = np.where(i_follows[m], c[m, 1], c[m, 0])
        print(
            f"  {name}: {int(m.sum())} samples, data's follower c > leader c "
            f"{100 * (c_follow > c_lead).mean():.1f} %"
        )
    crossing, i_later = (
        a.numpy() for a in crossing_roles(samples.features_i, samples.features_j, model)
    )
    print("\nCrossings (paths cross ahead of both within 5 s, heading difference 30–150°):")
    for name in sorted(set(types[crossing].tolist())):
        m = crossing & (types == name)
        c_later = np.where(i_later[m], c[m, 0], c[m, 1])
        c_earlier = np.where(i_later[m], c[m, 1], c[m, 0])
        print(
            f"  {name}: {int(m.sum())} samples, data's later c > earlier c "
            f"{100 * (c_later > c_earlier).mean():.1f} %"
        )
    beyond = int((dtheta > 100).sum())
    print(f"  samples with heading difference > 100°: {beyond}, car following among them: 0 by")
    print("  definition (the role needs ≤ 20°)")


if __name__ == "__main__":
    main()
