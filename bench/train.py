"""Training throughput of the γ network: pair samples per second, per encoder preset.

For the state-only MLP, the CPU default (small CNN on the 64 px raster) and the paper preset
(ResNet-18 on the 224 px raster), on the shared AV2 sensor log when present (else a synthetic
road scene): raster rendering speed, and optimizer steps (forward, backward, Adam) over batches of
``steps_per_batch`` (scene, step) groups with their rasters already rendered, all in one run so
the figures compare.

    python bench/train.py [--device cpu|cuda] [--batches 3] [--steps-per-batch 16]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from racbf.data import load_scenes, pairs
from racbf.learn.config import TrainConfig
from racbf.learn.dataset import Split
from racbf.learn.loss import responsibility_loss
from racbf.learn.model import GammaNet, ModelConfig
from racbf.learn.shards import open_samples, write_samples
from racbf.learn.stream import PairStream, Part

SENSOR_LOG = Path(__file__).resolve().parents[1].parent / "shared/data/av2/sensor"
PRESETS = {
    "default: state-only MLP + lanes": TrainConfig(),
    "small CNN @64 px": TrainConfig(model=ModelConfig(encoder="small_cnn")),
    "paper ResNet-18 @224 px": TrainConfig.paper(),
}


def load_scene():
    if SENSOR_LOG.is_dir():
        return load_scenes("av2", str(SENSOR_LOG))[0], "AV2 sensor log"
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.learn.scenes import traffic_scene

    return traffic_scene(0, agents=12, steps=60), "synthetic road scene"


def bench_preset(name: str, config: TrainConfig, scene, rows, args) -> None:
    raster = None if config.model.encoder == "none" else config.raster
    with tempfile.TemporaryDirectory(prefix="bench_train_") as folder:
        write_samples(Path(folder), [(scene, rows)], replace(config, step_stride=1))
        samples = open_samples(Path(folder), 1)
        part = Part(samples, 0, np.arange(max(len(samples.types), 1), dtype=np.int16))
        data = PairStream(
            [part],
            Split("recording"),  # nothing held out
            False,
            args.steps_per_batch,
            0,
            False,
            1,
            raster=raster,
            scene_of=[scene].__getitem__,
        )
        groups = list(data.read_groups())
    generator = torch.Generator().manual_seed(0)
    order = torch.randperm(len(groups), generator=generator).tolist()
    chosen = [
        order[k * args.steps_per_batch : (k + 1) * args.steps_per_batch]
        for k in range(args.batches)
    ]
    started = time.perf_counter()
    batches = [data.collate(np.concatenate([groups[g] for g in group])) for group in chosen]
    render_s = time.perf_counter() - started
    rasters = sum(0 if b["rasters"] is None else b["rasters"].shape[0] for b in batches)
    pairs_n = sum(int(b["c_i"].shape[0]) for b in batches)
    net = GammaNet(config.model, len(config.raster.channels)).to(args.device).train()
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    moved = [
        {k: (v.to(args.device) if isinstance(v, torch.Tensor) else v) for k, v in b.items()}
        for b in batches
    ]

    def step(b):
        s_i, s_j = net.pair_scores(
            b["rasters"], b["raster_i"], b["raster_j"], b["features_i"], b["features_j"]
        )
        g_i, g_j = net.gate(*net.allocate(s_i, s_j), b["features_i"])
        loss = responsibility_loss(
            g_i, g_j, b["c_i"], b["c_j"], config.loss, penalised_sum=s_i + s_j
        ).total
        opt.zero_grad()
        loss.backward()
        opt.step()

    step(moved[0])  # warm-up
    if args.device.startswith("cuda"):
        torch.cuda.synchronize()
    started = time.perf_counter()
    for b in moved:
        step(b)
    if args.device.startswith("cuda"):
        torch.cuda.synchronize()
    train_s = time.perf_counter() - started
    render = f"{rasters / render_s:8.1f} rasters/s" if rasters else "   (no rasters)   "
    print(
        f"{name:26s} pairs {pairs_n:5d} rasters {rasters:5d} | render {render} | train "
        f"{pairs_n / train_s:9.1f} pairs/s {rasters / train_s:8.1f} rasters/s "
        f"| views per encoding {2 * pairs_n / rasters if rasters else float('nan'):.1f}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batches", type=int, default=3)
    parser.add_argument("--steps-per-batch", type=int, default=16)
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    args = parser.parse_args()
    scene, what = load_scene()
    rows = pairs(scene)
    print(
        f"{what}: {scene.num_agents} agents, {scene.num_steps} steps, {len(rows)} pairs; "
        f"device {args.device}, torch threads {torch.get_num_threads()}, "
        f"{args.steps_per_batch} steps/batch, {args.batches} batches"
    )
    for name in args.presets:
        bench_preset(name, PRESETS[name], scene, rows, args)


if __name__ == "__main__":
    main()
