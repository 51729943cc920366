"""Training runs (racbf.learn.train, `racbf train`): outputs, metrics, seeds, resume."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace

import lightning as L
import numpy as np
import pytest
import torch

from racbf.barrier import barrier_terms
from racbf.constraints import ra_cbf_constraint, worst_case_constraint
from racbf.data import pairs
from racbf.data.prepared import save_prepared
from racbf.data.raster import RasterConfig
from racbf.errors import RacbfError
from racbf.learn.config import TrainConfig, load_train_config
from racbf.learn.model import ModelConfig
from racbf.learn.train import fit
from tests.learn.scenes import traffic_scene

# every step (the default trains on every 5th): the tests count every pair
STATE_ONLY = TrainConfig(
    model=ModelConfig(encoder="none"), epochs=3, steps_per_batch=4, step_stride=1
)


def scenes_and_rows(count=3, steps=10, agents=4):
    scenes = [traffic_scene(k, agents=agents, steps=steps) for k in range(count)]
    return scenes, [pairs(s) for s in scenes]


def rates_of(scene, rows):
    """Even-split and worst-case violation shares of one scene, straight from the core math."""
    x, u = (torch.as_tensor(a) for a in (scene.states, scene.inputs))
    e = torch.as_tensor(scene.extents)
    i, j, t = (torch.as_tensor(rows[:, c]) for c in range(3))
    terms = barrier_terms(x[i, t], x[j, t], e[i], e[j])
    even = torch.cat(
        [ra_cbf_constraint(terms, u[i, t], 0.0), ra_cbf_constraint(terms.swapped(), u[j, t], 0.0)]
    )
    worst = torch.cat(
        [worst_case_constraint(terms, u[i, t]), worst_case_constraint(terms.swapped(), u[j, t])]
    )
    return float((even < 0).double().mean()), float((worst < 0).double().mean())


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """One uninterrupted 3-epoch run: (run directory, metrics)."""
    run = tmp_path_factory.mktemp("straight") / "run"
    scenes, rows = scenes_and_rows()
    return run, fit(scenes, rows, run, STATE_ONLY, progress=False)


def test_run_directory_and_metrics(straight):
    scenes, rows = scenes_and_rows()
    run, metrics = straight
    for name in ("model.pt", "config.yaml", "data.json", "metrics.json", "checkpoints/last.ckpt"):
        assert (run / name).is_file(), name
    record = json.loads((run / "data.json").read_text())
    assert record["scenes"] == 3 and record["pair_samples"] == sum(len(r) for r in rows)
    assert record["fingerprint"].startswith("blake2b:")
    assert list((run / "logs" / "csv").glob("*/metrics.csv"))
    assert list((run / "logs" / "tensorboard").glob("*/events.out.tfevents.*"))
    state = torch.load(run / "model.pt", weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    assert load_train_config(run / "config.yaml") == STATE_ONLY
    assert json.loads((run / "metrics.json").read_text()) == metrics
    rates = metrics["validation_constraint_violation"]
    assert set(rates) == {"learned", "even_split", "worst_case"}
    per_scene = [rates_of(s, r) for s, r in zip(scenes, rows, strict=True)]
    held = [
        k
        for k, (even, worst) in enumerate(per_scene)
        if even == pytest.approx(rates["even_split"])
        and worst == pytest.approx(rates["worst_case"])
    ]
    assert len(held) == 1 and metrics["split"] == "recording"
    assert metrics["validation_constraints"] == 2 * len(rows[held[0]])


def test_fixed_seed_gives_identical_metrics_and_weights(straight, tmp_path):
    scenes, rows = scenes_and_rows()
    run_a, a = straight
    b = fit(scenes, rows, tmp_path / "b", STATE_ONLY, progress=False)
    assert a == b
    wa = torch.load(run_a / "model.pt", weights_only=True)
    wb = torch.load(tmp_path / "b" / "model.pt", weights_only=True)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    # byte for byte: nothing in the file depends on its name or the time it was written
    assert (run_a / "model.pt").read_bytes() == (tmp_path / "b" / "model.pt").read_bytes()
    c = fit(scenes, rows, tmp_path / "c", replace(STATE_ONLY, seed=1), progress=False)
    assert c["losses"] != a["losses"]


def test_weight_seed_draws_other_weights_on_the_same_split(straight, tmp_path):
    scenes, rows = scenes_and_rows(count=5)
    base = fit(scenes, rows, tmp_path / "base", STATE_ONLY, progress=False)
    same = fit(scenes, rows, tmp_path / "same", replace(STATE_ONLY, weight_seed=0), progress=False)
    other = fit(
        scenes, rows, tmp_path / "other", replace(STATE_ONLY, weight_seed=1), progress=False
    )
    moved = fit(scenes, rows, tmp_path / "moved", replace(STATE_ONLY, seed=1), progress=False)
    assert base is not None and same is not None and other is not None and moved is not None
    weights = (tmp_path / "base" / "model.pt").read_bytes()
    assert (tmp_path / "same" / "model.pt").read_bytes() == weights  # weight_seed 0 is seed 0
    assert (tmp_path / "other" / "model.pt").read_bytes() != weights
    assert other["validation_recordings"] == base["validation_recordings"]
    assert other["validation_constraints"] == base["validation_constraints"]
    assert moved["validation_recordings"] != base["validation_recordings"]  # seed moves the split


class LearningRates(L.Callback):
    """Records the optimizer's learning rate at the first batch of every epoch."""

    def __init__(self):
        self.rates: list[float] = []

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        if batch_idx == 0:
            self.rates.append(trainer.optimizers[0].param_groups[0]["lr"])


def test_cosine_schedule_lowers_the_rate_along_a_half_cosine(tmp_path):
    scenes, rows = scenes_and_rows()
    config = replace(STATE_ONLY, epochs=4, learning_rate=2e-3, lr_schedule="cosine")
    seen = LearningRates()
    fit(scenes, rows, tmp_path / "cosine", config, progress=False, callbacks=[seen])
    expected = [2e-3 * (1 + math.cos(math.pi * e / 4)) / 2 for e in range(4)]
    assert seen.rates == pytest.approx(expected, rel=1e-12)  # 2e-3, 1.71e-3, 1e-3, 2.9e-4
    assert load_train_config(tmp_path / "cosine" / "config.yaml").lr_schedule == "cosine"
    constant = LearningRates()
    fit(
        scenes,
        rows,
        tmp_path / "constant",
        replace(config, lr_schedule="constant"),
        progress=False,
        callbacks=[constant],
    )
    assert constant.rates == [2e-3] * 4
    killed = tmp_path / "killed"  # the schedule's state is in the checkpoint
    with pytest.raises(RuntimeError, match="killed"):
        fit(scenes, rows, killed, config, progress=False, callbacks=[Crash()])
    resumed = LearningRates()
    fit(scenes, rows, killed, config, resume=True, progress=False, callbacks=[resumed])
    assert resumed.rates == pytest.approx(expected[1:], rel=1e-12)
    assert (killed / "model.pt").read_bytes() == (tmp_path / "cosine" / "model.pt").read_bytes()


class Crash(L.Callback):
    """Simulates a kill at the start of the second epoch (after the first checkpoint)."""

    def on_train_epoch_start(self, trainer, module):
        if trainer.current_epoch == 1:
            raise RuntimeError("killed")


def test_resume_after_a_kill_continues_exactly(straight, tmp_path):
    scenes, rows = scenes_and_rows()
    config = STATE_ONLY
    with pytest.raises(RuntimeError, match="killed"):
        fit(scenes, rows, tmp_path / "killed", config, progress=False, callbacks=[Crash()])
    killed = tmp_path / "killed"
    assert (killed / "checkpoints" / "last.ckpt").is_file()
    assert not (killed / "model.pt").exists() and not (killed / "metrics.json").exists()
    with pytest.raises(RacbfError, match="--resume"):
        fit(scenes, rows, killed, config, progress=False)
    resumed = fit(scenes, rows, killed, config, resume=True, progress=False)
    assert resumed == straight[1]
    w1 = torch.load(straight[0] / "model.pt", weights_only=True)
    w2 = torch.load(killed / "model.pt", weights_only=True)
    assert all(torch.equal(w1[k], w2[k]) for k in w1)


def test_refusals(tmp_path):
    scenes, rows = scenes_and_rows(count=2)
    with pytest.raises(RacbfError, match="nothing to resume"):
        fit(scenes, rows, tmp_path / "none", STATE_ONLY, resume=True, progress=False)
    fit(scenes, rows, tmp_path / "done", replace(STATE_ONLY, epochs=1), progress=False)
    with pytest.raises(RacbfError, match="already holds a trained model"):
        fit(scenes, rows, tmp_path / "done", STATE_ONLY, progress=False)
    lonely = [traffic_scene(0, agents=2, steps=1)]
    with pytest.raises(RacbfError, match="validation split"):
        fit(lonely, [pairs(lonely[0])], tmp_path / "lonely", STATE_ONLY, progress=False)


def test_raster_model_trains_on_one_scene_with_a_time_split(tmp_path):
    scenes, rows = scenes_and_rows(count=1, steps=12)
    config = TrainConfig(
        model=ModelConfig(encoder="small_cnn", feature_dim=32),
        raster=RasterConfig(size_px=32, resolution_m_per_px=2.0),
        epochs=1,
    )
    metrics = fit(scenes, rows, tmp_path / "run", config, progress=False)
    assert metrics["split"] == "time" and metrics["validation_sum_gamma_negative"] == 0.0


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "racbf.cli", *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_cli_train(tmp_path):
    scenes, _ = scenes_and_rows()
    save_prepared(scenes, tmp_path / "prep")
    (tmp_path / "cfg.yaml").write_text("model: {encoder: none}\nsteps_per_batch: 4\n")
    done = cli(
        "train",
        "--data",
        str(tmp_path / "prep"),
        "--out",
        str(tmp_path / "run"),
        "--epochs",
        "1",
        "--config",
        str(tmp_path / "cfg.yaml"),
        "--no-progress",
    )
    assert done.returncode == 0, done.stderr
    assert "held-out constraint violation" in done.stdout
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["epochs"] == 1
    (tmp_path / "bad.yaml").write_text("model: {encoder: none}\nlr: 3\n")
    bad = cli(
        "train",
        "--data",
        str(tmp_path / "prep"),
        "--out",
        str(tmp_path / "run2"),
        "--config",
        str(tmp_path / "bad.yaml"),
    )
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines() == [
        f"racbf: error: {tmp_path / 'bad.yaml'}: unknown key 'lr' (known: "
        + ", ".join(sorted(TrainConfig.__dataclass_fields__))
        + ")"
    ]
    assert not (tmp_path / "run2").exists()
    np.testing.assert_equal(
        cli("train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "r3")).returncode, 1
    )


def windowed(source: str, recordings: int, seed: int) -> list:
    """Scenes named like windows of recordings (``<recording>@<start>``), 2 per recording."""
    return [
        traffic_scene(seed + 2 * r + w, agents=4, steps=8, scene_id=f"{source}{r}@{5 * w}")
        for r in range(recordings)
        for w in range(2)
    ]


def test_several_sources_split_by_recording_and_report_each(tmp_path):
    from racbf.data.windows import recording_id

    scenes = windowed("a", 4, 0) + windowed("b", 3, 50)
    sources = ["alpha"] * 8 + ["beta"] * 6
    rows = [pairs(s) for s in scenes]
    metrics = fit(scenes, rows, tmp_path / "run", STATE_ONLY, progress=False, sources=sources)
    held = metrics["validation_recordings"]
    assert held == sorted(held) and {h.split(":")[0] for h in held} == {"alpha", "beta"}
    held_scenes = [
        k for k, s in enumerate(scenes) if f"{sources[k]}:{recording_id(s.scene_id)}" in held
    ]
    assert len(held_scenes) == 2 * len(held)  # both windows of every held-out recording
    per_source = metrics["validation_per_source"]
    assert set(per_source) == {"alpha", "beta"}
    for name, fig in per_source.items():
        mine = [k for k in held_scenes if sources[k] == name]
        n = sum(len(rows[k]) for k in mine)
        even = sum(rates_of(scenes[k], rows[k])[0] * len(rows[k]) for k in mine) / n
        worst = sum(rates_of(scenes[k], rows[k])[1] * len(rows[k]) for k in mine) / n
        assert fig["pairs"] == n
        assert fig["violation"]["even_split"] == pytest.approx(even)
        assert fig["violation"]["worst_case"] == pytest.approx(worst)
    overall = metrics["validation_overall"]
    assert overall["pairs"] == sum(f["pairs"] for f in per_source.values())
    assert overall["violation"] == pytest.approx(metrics["validation_constraint_violation"])
    assert set(metrics["validation_per_type_pair"]) == {"vehicle-vehicle"}
    assert overall["car_following"]["samples"] > 0  # cars in line on the two-lane road


def test_cli_trains_on_several_prepared_datasets(tmp_path):
    save_prepared(windowed("a", 3, 0), tmp_path / "p1", source="alpha")
    save_prepared(windowed("b", 3, 20), tmp_path / "p2", source="beta")
    (tmp_path / "cfg.yaml").write_text("model: {encoder: none}\n")
    args = ["train", "--data", str(tmp_path / "p1"), "--data", str(tmp_path / "p2")]
    done = cli(
        *args,
        "--out",
        str(tmp_path / "run"),
        "--epochs",
        "1",
        "--config",
        str(tmp_path / "cfg.yaml"),
        "--no-progress",
    )
    assert done.returncode == 0, done.stderr
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert set(metrics["validation_per_source"]) == {"alpha", "beta"}
    assert "  alpha: " in done.stdout and "  beta: " in done.stdout
    record = json.loads((tmp_path / "run" / "data.json").read_text())
    assert record["scenes"] == 12
    twice = cli(
        "train",
        "--data",
        str(tmp_path / "p1"),
        "--data",
        str(tmp_path / "p1"),
        "--out",
        str(tmp_path / "r2"),
    )
    assert twice.returncode == 1 and "given twice" in twice.stderr


def test_step_stride_keeps_every_kth_step(tmp_path):
    scenes, rows = scenes_and_rows(count=3, steps=10)
    config = replace(STATE_ONLY, epochs=1, step_stride=3)
    metrics = fit(scenes, rows, tmp_path / "run", config, progress=False)
    kept = sum(int(np.sum(r[:, 2] % 3 == 0)) for r in rows)
    assert 0 < kept < sum(len(r) for r in rows)
    assert metrics["train_constraints"] + metrics["validation_constraints"] == 2 * kept
