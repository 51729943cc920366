"""Data-parallel training on Ray Train (racbf.learn.distributed) against one process."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from racbf.data.prepared import save_prepared
from racbf.learn.config import TrainConfig
from racbf.learn.model import ModelConfig
from racbf.learn.train import fit_prepared
from racbf.pipelines.prepare import write_pair_samples
from tests.learn.scenes import traffic_scene

pytest.importorskip("ray")
pytest.importorskip("ray.train.lightning")

# every pair of 4 cars at every step: each (scene, step) group holds 6 pairs, so a batch's mean
# loss is the mean of its halves' and two workers' averaged gradients equal one process's
ALL_PAIRS = {"radius": 1000.0, "theta_max_deg": 180.0, "vehicles_only": True}


def config(steps_per_batch: int) -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(encoder="none"), epochs=1, steps_per_batch=steps_per_batch, step_stride=1
    )


def test_two_workers_match_one_process_with_the_same_effective_batch(tmp_path):
    from racbf.learn.distributed import fit_on_ray

    scenes = [traffic_scene(k, agents=4, steps=8) for k in range(5)]
    summary = save_prepared(scenes, tmp_path / "d", pairs_options=ALL_PAIRS)
    assert all(f["pairs"] == 6 * 8 for f in summary["files"])
    write_pair_samples(tmp_path / "d", summary)
    one = fit_prepared([tmp_path / "d"], tmp_path / "one", config(4), progress=False)
    two = fit_on_ray([tmp_path / "d"], tmp_path / "two", config(2), workers=2)
    assert one is not None
    assert json.loads((tmp_path / "two" / "metrics.json").read_text()) == two
    # the same split and samples: 4 training scenes × 8 steps × 6 pairs, data-only rates equal
    assert two["train_constraints"] == one["train_constraints"] == 2 * 4 * 8 * 6
    assert two["validation_recordings"] == one["validation_recordings"]
    for rates in ("validation_constraint_violation", "train_constraint_violation"):
        for key in ("even_split", "worst_case"):
            assert two[rates][key] == one[rates][key]
    w1 = torch.load(tmp_path / "one" / "model.pt", weights_only=True)
    w2 = torch.load(tmp_path / "two" / "model.pt", weights_only=True)
    start = torch.load(tmp_path / "one" / "checkpoints" / "last.ckpt", weights_only=True)
    assert int(start["global_step"]) == 8  # 32 groups, 4 per optimizer step
    moved = max(float((w1[k] - w2[k]).abs().max()) for k in w1)
    assert moved < 1e-5, moved
    assert (tmp_path / "two" / "checkpoints" / "last.ckpt").exists()


def test_cli_refuses_an_unreachable_ray_address_in_one_line(tmp_path):
    scenes = [traffic_scene(k, agents=3, steps=4) for k in range(2)]
    write_pair_samples(tmp_path / "d", save_prepared(scenes, tmp_path / "d"))
    args = ["--data", str(tmp_path / "d"), "--out", str(tmp_path / "run"), "--workers", "2"]
    done = subprocess.run(
        [sys.executable, "-m", "racbf.cli", "train", *args, "--ray-address", "127.0.0.1:9"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--ray-address 127.0.0.1:9" in lines[0], done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "run").exists()
