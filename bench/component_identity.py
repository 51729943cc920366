"""Benchmark check: the component filter and the control filter give the same numbers as a
baseline commit, array by array.

    python bench/component_identity.py [--baseline 8ae2b65]

Runs the baseline commit's ``src`` (extracted with ``git archive``, as bench/rows.py does) and
the working tree's, each in a fresh process, on the same steps, and prints whether every array
is identical (``np.array_equal``), max |Δ| where not. The steps: every :class:`racbf.FilterStep`
field of :class:`racbf.SafetyFilter` steps (even split, worst case, none, heading margin,
without keep-braking, with ``least_violation`` / ``road_first`` / ``neighbour_slack`` and the
acceleration cost, and learned γ of two seeded exports through onnxruntime: the default
features and the every-user preset's) on the held-out steps of tests/agents/held_out.py (with
and without the scene's road and the neighbours' yaw rates) and on 40 random traffic steps of
0–32 neighbours with a straight road, one ``step_many`` batch per filter; and every
:class:`racbf.control.filter.FilterResult` array of batched control-filter calls (48 agents × 6
neighbours, road and extra rows, six settings).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from rows import ROOT, baseline_source, compare

CHILD = r"""
import sys
import tempfile

sys.path.insert(0, sys.argv[2])  # the repository root, for tests.agents.held_out
from pathlib import Path
import numpy as np, torch
torch.set_num_threads(1)
import racbf
from racbf import atomic
from racbf.config import config_to_yaml
from racbf.learn.checkpoint import save_state_dict
from racbf.learn.config import TrainConfig
from racbf.learn.model import GammaNet
from racbf.learn.spec import ModelConfig
from racbf.pipelines.export import export_model
from dataclasses import replace
from tests.agents.held_out import STEPS, step_inputs

def export(root, config, seed):
    torch.manual_seed(seed)
    run = root / f"run{seed}"; run.mkdir()
    save_state_dict(GammaNet(config.model, len(config.raster.channels)), run / "model.pt")
    atomic.write_text(run / "config.yaml", config_to_yaml(config))
    export_model(run, root / f"export{seed}")
    return root / f"export{seed}"

out = {}
root = Path(tempfile.mkdtemp())
configs = {"default": TrainConfig(), "every": TrainConfig.every_user()}
filters = {"even": racbf.SafetyFilter(), "worst": racbf.SafetyFilter(mode="worst_case"),
           "even_margin": racbf.SafetyFilter(heading_margin=0.05),
           "none": racbf.SafetyFilter(mode="none"),
           "worst_opts": racbf.SafetyFilter(mode="worst_case", least_violation=("worst_case",), neighbour_slack=("worst_case",)),
           "even_opts": racbf.SafetyFilter(road_first=("even_split",), neighbour_slack=("even_split",), cost="acceleration"),
           "even_nobrake": racbf.SafetyFilter(keep_braking=False)}
for k, (name, cfg) in enumerate(configs.items()):
    cfg = replace(cfg, model=replace(cfg.model, encoder="none"))
    filters[f"learned_{name}"] = racbf.SafetyFilter(gamma_model=racbf.load_gamma_model(export(root, cfg, k)), mode="learned")
rng = np.random.default_rng(0)
ROAD = racbf.Road.from_polygons([np.array([[-100.0, -6.0], [200.0, -6.0], [200.0, 12.0], [-100.0, 12.0]])])
def record(key, s):
    for f in ("u", "slack", "gamma", "h", "constraint", "intervened"):
        out[f"{key}/{f}"] = np.asarray(getattr(s, f))
for fname, filt in filters.items():
    for seed, t in STEPS[::2]:
        scene, ego, ext, others, sizes, u_des, rates = step_inputs(seed, t)
        road = racbf.Road.from_scene(scene)
        record(f"{fname}/held/{seed}/{t}", filt.step(ego, ext, others, sizes, u_des, others_yaw_rate=rates, road=road))
        record(f"{fname}/held_noroad/{seed}/{t}", filt.step(ego, ext, others, sizes, u_des))
    for k in range(40):
        n = int(rng.integers(0, 33))
        ego = np.array([0.0, 0.0, rng.uniform(0, 20), rng.normal(0, 0.1)])
        others = np.stack([rng.uniform(-40, 40, n), rng.uniform(-10, 10, n), rng.uniform(0, 15, n),
                           rng.normal(0, 0.2, n) + np.pi * (rng.random(n) < 0.3)], -1).reshape(n, 4)
        sizes = np.tile([4.5, 1.9], (n, 1))
        u_des = np.array([rng.uniform(-6, 3), rng.uniform(-0.3, 0.3)])
        rates = rng.normal(0, 0.2, n)
        record(f"{fname}/rand/{k}", filt.step(ego, [4.5, 1.9], others, sizes, u_des, others_yaw_rate=rates, road=ROAD))
        record(f"{fname}/rand_noroad/{k}", filt.step(ego, [4.5, 1.9], others, sizes, u_des))
    # batched
    B, N = 64, 8
    ego = np.stack([np.zeros(B), rng.uniform(-3, 3, B), rng.uniform(0, 20, B), rng.normal(0, .1, B)], -1)
    others = np.stack([rng.uniform(-40, 40, (B, N)), rng.uniform(-10, 10, (B, N)), rng.uniform(0, 15, (B, N)), rng.normal(0, .2, (B, N))], -1)
    mask = rng.random((B, N)) < 0.8
    record(f"{fname}/many", filt.step_many(ego, np.tile([4.5, 1.9], (B, 1)), others, np.ones((B, N, 2)) * [4.5, 1.9],
                                           np.tile([1.0, 0.0], (B, 1)), mask=mask, others_yaw_rate=rng.normal(0, .2, (B, N)), road=ROAD))
# the control filter, batched, with road rows and extra rows
from racbf.control.filter import FilterConfig, SafetyFilter as QP
from racbf.control.rows import AffineRows
for k, cfg in enumerate([FilterConfig(), FilterConfig(mode="worst_case"), FilterConfig(mode="none"),
            FilterConfig(mode="worst_case", least_violation=("worst_case",)), FilterConfig(road_first=("even_split",), neighbour_slack=("even_split",)),
            FilterConfig(mode="learned")]):
    B, N = 48, 6
    ego = np.stack([np.zeros(B), rng.uniform(-3, 3, B), rng.uniform(0, 20, B), rng.normal(0, .1, B)], -1)
    others = np.stack([rng.uniform(-30, 30, (B, N)), rng.uniform(-6, 6, (B, N)), rng.uniform(0, 15, (B, N)), rng.normal(0, .2, (B, N))], -1)
    mask = rng.random((B, N)) < 0.8
    road = ROAD.rows(ego, np.tile([4.5, 1.9], (B, 1)), cfg.barrier.horizon, cfg.road)
    extra = AffineRows(rng.normal(size=(B, 3, 2)), rng.normal(size=(B, 3)), rng.random((B, 3)) < 0.5, None, 2.0)
    gamma = rng.normal(0, 0.3, (B, N)) if cfg.mode == "learned" else None
    r = QP(cfg)(ego, np.tile([4.5, 1.9], (B, 1)), others, np.ones((B, N, 2)) * [4.5, 1.9], mask, np.stack([rng.uniform(-8, 3, B), rng.normal(0, .2, B)], -1), gamma, road=road, extra=[extra])
    for f in ("u", "slack", "intervention", "constraint", "converged", "road_slack", "extra_slack"):
        out[f"qp{k}/{f}"] = np.asarray(getattr(r, f))
np.savez(sys.argv[1], **out)
print(len(out))
"""


def run_side(src: Path, dump: Path) -> int:
    """Dump one side's arrays into ``dump``; returns how many."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, "-c", CHILD, str(dump), str(ROOT)]
    done = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, cwd=ROOT)
    return int(done.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="8ae2b65")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base_src = baseline_source(args.baseline, Path(tmp))
        dumps = [Path(tmp) / "baseline.npz", Path(tmp) / "tree.npz"]
        counts = [run_side(src, dump) for src, dump in zip((base_src, ROOT / "src"), dumps)]
        differ = compare(*dumps)
        print(f"baseline {args.baseline}: {counts[0]} arrays, working tree: {counts[1]}")
        print("outputs identical" if not differ else "outputs differ:\n  " + "\n  ".join(differ))


if __name__ == "__main__":
    main()
