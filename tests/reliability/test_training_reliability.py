"""Hostile training runs (racbf.learn.train, `racbf train`): refused options, data and run
directories leave nothing behind; a diverging loss stops the run without a model."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import lightning as L
import pytest
import torch

from racbf.data import pairs
from racbf.data.prepared import save_prepared
from racbf.errors import RacbfError
from racbf.learn.config import TrainConfig, load_train_config
from racbf.learn.model import GammaNet, ModelConfig
from racbf.learn.train import fit
from tests.learn.scenes import traffic_scene

STATE_ONLY = TrainConfig(
    model=ModelConfig(encoder="none"), epochs=2, steps_per_batch=4, step_stride=1
)  # every step: the tests poison particular steps
DIVERGING = replace(STATE_ONLY, learning_rate=1e30)  # finite, but Adam's first steps blow up


def data(seed: int = 0, count: int = 3):
    scenes = [traffic_scene(seed + k, agents=4, steps=10) for k in range(count)]
    return scenes, [pairs(s) for s in scenes]


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (relative path -> bytes)."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_refused_options_leave_no_run_directory(tmp_path):
    scenes, rows = data()
    cases = [
        ({"epochs": 0}, {}, "bad training option epochs=0: epochs must be ≥ 1, got 0"),
        (
            {},
            {"accelerator": "bogus"},
            (
                "bad training option (accelerator='bogus', devices=1, "
                "strategy='auto', num_nodes=1): You selected an invalid "
                "accelerator name"
            ),
        ),
        ({}, {"strategy": "nonsense"}, "You selected an invalid strategy name"),
        ({}, {"devices": 0}, "devices must be ≥ 1, got 0"),
    ]
    if not torch.cuda.is_available():
        cases.append(({}, {"accelerator": "cuda"}, "can not run on your system"))
    for k, (kwargs, hardware, message) in enumerate(cases):
        out = tmp_path / f"run{k}"
        with pytest.raises(RacbfError) as err:
            fit(scenes, rows, out, STATE_ONLY, progress=False, trainer_overrides=hardware, **kwargs)
        assert message in str(err.value) and "\n" not in str(err.value)
        assert not out.exists(), message


def test_a_diverging_loss_stops_the_run_and_saves_no_model(tmp_path):
    scenes, rows = data()
    out = tmp_path / "run"
    with pytest.raises(RacbfError) as err:
        fit(scenes, rows, out, DIVERGING, progress=False)
    message = str(err.value)
    assert message.startswith("training diverged at epoch 0 step ")
    assert (
        ": training loss is nan; nothing else was saved (no model.pt, no metrics.json): "
        f"{out} keeps config.yaml, data.json and logs/" in message
    )
    assert not (out / "model.pt").exists() and not (out / "metrics.json").exists()
    assert not (out / "checkpoints").exists()  # it diverged in the first epoch
    assert load_train_config(out / "config.yaml") == DIVERGING  # what was kept says what ran


class PoisonWeights(L.Callback):
    """Turns a weight NaN at the start of the second epoch (after the first checkpoint)."""

    def on_train_epoch_start(self, trainer, module):
        if trainer.current_epoch == 1:
            with torch.no_grad():
                module.net.head[0].weight[0, 0] = float("nan")


def test_divergence_after_a_checkpoint_names_the_checkpoint_kept(tmp_path):
    scenes, rows = data()
    out = tmp_path / "run"
    with pytest.raises(RacbfError) as err:
        fit(scenes, rows, out, STATE_ONLY, progress=False, callbacks=[PoisonWeights()])
    kept = sorted(p.name for p in (out / "checkpoints").glob("epoch=*.ckpt"))
    assert len(kept) == 1 and kept[0].startswith("epoch=0-")
    assert str(err.value).startswith("training diverged at epoch 1 step ")
    assert f"and checkpoints/{kept[0]} (saved before the divergence" in str(err.value)
    assert not (out / "model.pt").exists()
    state = torch.load(out / "checkpoints" / kept[0], weights_only=True)["state_dict"]
    assert all(bool(torch.isfinite(v).all()) for v in state.values())


def test_another_runs_config_is_never_overwritten(tmp_path):
    scenes, rows = data()
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.yaml").write_text("epochs: 7\n")
    with pytest.raises(RacbfError, match="holds the config.yaml of another run"):
        fit(scenes, rows, out, STATE_ONLY, progress=False)
    assert snapshot(out) == {"config.yaml": b"epochs: 7\n"}


class KillAtFirstBatch(L.Callback):
    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        raise RuntimeError("killed")


def test_a_run_killed_before_its_first_checkpoint_may_start_again(tmp_path):
    scenes, rows = data()
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="killed"):
        fit(scenes, rows, out, STATE_ONLY, progress=False, callbacks=[KillAtFirstBatch()])
    assert {"config.yaml", "data.json"} <= set(snapshot(out))
    kept = snapshot(out)
    with pytest.raises(RacbfError, match="holds the config.yaml of another run"):
        fit(scenes, rows, out, replace(STATE_ONLY, seed=5), progress=False)
    other_scenes, other_rows = data(seed=10)
    with pytest.raises(RacbfError, match="holds the config.yaml of another run"):
        fit(other_scenes, other_rows, out, STATE_ONLY, progress=False)
    assert snapshot(out) == kept
    metrics = fit(scenes, rows, out, STATE_ONLY, progress=False)  # the same run: nothing lost
    assert metrics["epochs"] == 2 and (out / "model.pt").is_file()


class KillAtEpoch(L.Callback):
    def __init__(self, epoch: int):
        self.epoch = epoch

    def on_train_epoch_start(self, trainer, module):
        if trainer.current_epoch == self.epoch:
            raise RuntimeError("killed")


def test_resume_with_other_data_or_fewer_epochs_is_refused(tmp_path):
    scenes, rows = data()
    out = tmp_path / "run"
    config = replace(STATE_ONLY, epochs=3)
    with pytest.raises(RuntimeError, match="killed"):
        fit(scenes, rows, out, config, progress=False, callbacks=[KillAtEpoch(2)])
    before = snapshot(out)
    recorded = json.loads((out / "data.json").read_text())["fingerprint"]

    other_scenes, other_rows = data(seed=10)
    with pytest.raises(RacbfError) as err:
        fit(other_scenes, other_rows, out, resume=True, progress=False)
    assert str(err.value).startswith(
        f"{out}: --resume with other data than the run was "
        f"trained on (data.json records {recorded}, the data given"
    )
    # one changed input value is other data too
    changed = [replace(scenes[0], inputs=scenes[0].inputs * 1.001), *scenes[1:]]
    with pytest.raises(RacbfError, match="other data"):
        fit(changed, rows, out, resume=True, progress=False)
    with pytest.raises(RacbfError) as err:
        fit(scenes, rows, out, resume=True, epochs=1, progress=False)
    assert str(err.value) == (
        f"{out}: the run's last checkpoint is from epoch 2; --epochs 1 is fewer (pass --epochs ≥ 2)"
    )
    assert snapshot(out) == before  # refusals touch nothing

    metrics = fit(scenes, rows, out, resume=True, epochs=4, progress=False)
    assert metrics["epochs"] == 4
    assert load_train_config(out / "config.yaml") == replace(config, epochs=4)  # the run's config


def test_resume_of_a_run_without_a_data_record_is_refused(tmp_path):
    scenes, rows = data()
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="killed"):
        fit(scenes, rows, out, STATE_ONLY, progress=False, callbacks=[KillAtEpoch(1)])
    (out / "data.json").unlink()
    with pytest.raises(
        RacbfError, match="data.json: missing, so the run's training data cannot be checked"
    ):
        fit(scenes, rows, out, resume=True, progress=False)


def test_non_finite_data_are_refused_before_writing(tmp_path):
    scenes, rows = data()
    inputs = scenes[1].inputs.copy()
    inputs[:, 4, 0] = float("nan")  # every agent's acceleration at step 4
    scenes[1] = replace(scenes[1], inputs=inputs)
    with pytest.raises(RacbfError) as err:
        fit(scenes, rows, tmp_path / "run", STATE_ONLY, progress=False)
    assert str(err.value).startswith(f"scene '{scenes[1].scene_id}' step 4 agents car")
    assert "is not a finite number (the data hold NaN or inf states or inputs)" in str(err.value)
    assert not (tmp_path / "run").exists()


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "racbf.cli", *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )


def in_process_cli(capsys, *args: str) -> tuple[int, str]:
    """``racbf ARGS`` through the CLI's entry point in this process: (exit status, stderr)."""
    from racbf.cli import main

    with pytest.raises(SystemExit) as done:
        main(list(args))
    return done.value.code, capsys.readouterr().err


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    root = tmp_path_factory.mktemp("prepared")
    save_prepared(data()[0], root / "prep")
    return root / "prep"


def test_cli_refusals_are_one_line_and_write_nothing(prepared, tmp_path, capsys):
    (tmp_path / "nan.yaml").write_text("model: {encoder: none}\nlearning_rate: .nan\n")
    code, err = in_process_cli(
        capsys,
        "train",
        "--data",
        str(prepared),
        "--out",
        str(tmp_path / "a"),
        "--config",
        str(tmp_path / "nan.yaml"),
    )
    assert code == 1 and err.splitlines() == [
        (
            f"racbf: error: {tmp_path / 'nan.yaml'}: 'learning_rate': must be a finite number, "
            "got nan"
        )
    ]
    code, err = in_process_cli(
        capsys,
        "train",
        "--data",
        str(prepared),
        "--out",
        str(tmp_path / "b"),
        "--accelerator",
        "bogus",
        "--no-progress",
    )
    assert code == 1 and len(err.splitlines()) == 1
    assert err.startswith("racbf: error: bad training option (accelerator='bogus'")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nan.yaml"]  # no run, no lock left


def test_cli_divergence_exits_1_without_a_model(prepared, tmp_path):
    (tmp_path / "lr.yaml").write_text("model: {encoder: none}\nlearning_rate: 1.0e+30\n")
    done = run_cli(
        "train",
        "--data",
        str(prepared),
        "--out",
        str(tmp_path / "run"),
        "--config",
        str(tmp_path / "lr.yaml"),
        "--epochs",
        "1",
        "--no-progress",
    )
    assert done.returncode == 1, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("racbf: error: training diverged at epoch 0 ")
    assert "no model.pt" in lines[0]
    assert not (tmp_path / "run" / "model.pt").exists()
    assert not (tmp_path / "run" / "metrics.json").exists()


def test_cli_hostile_config_files_are_one_line_refusals(prepared, tmp_path, capsys):
    from tests.core.test_config import billion_laughs

    configs = tmp_path / "configs"
    configs.mkdir()
    (configs / "bomb.yaml").write_text(billion_laughs())
    (configs / "deep.yaml").write_text("epochs: " + "[" * 20_000 + "]" * 20_000 + "\n")
    (configs / "workers.yaml").write_text("model: {encoder: none}\nnum_workers: 100000\n")
    os.mkfifo(configs / "fifo.yaml")
    cases = {
        configs / "bomb.yaml": "its aliases expand to more than 100000 nodes",
        configs / "deep.yaml": "nested deeper than 64 levels",
        configs / "fifo.yaml": "not a regular file",
        Path("/dev/zero"): "not a regular file",
        configs / "workers.yaml": "num_workers must be ≤ 64 (DataLoader worker processes), "
        "got 100000",
    }
    for config, message in cases.items():
        out = tmp_path / "run"
        code, err = in_process_cli(
            capsys, "train", "--data", str(prepared), "--out", str(out), "--config", str(config)
        )
        assert code == 1 and len(err.splitlines()) == 1, err
        assert err.startswith(f"racbf: error: {config}: ") and message in err
        assert not out.exists()


class FirstEpoch(L.Callback):
    """Records the epoch a (resumed) fit starts at."""

    def __init__(self):
        self.first: int | None = None

    def on_train_epoch_start(self, trainer, module):
        if self.first is None:
            self.first = trainer.current_epoch


@pytest.mark.parametrize("links", ["dereferenced", "kept", "dangling"])
def test_a_copied_run_resumes_from_its_newest_checkpoint_every_time(tmp_path, links):
    """A run folder copied elsewhere (``cp -rL``: last.ckpt a copy; ``cp -a``: a link; or a
    link to where the run used to be) resumes twice and ends where an uninterrupted run ends,
    with one checkpoint and last.ckpt linked to it."""
    scenes, rows = data()
    config = replace(STATE_ONLY, epochs=4)
    straight = fit(scenes, rows, tmp_path / "straight", config, progress=False)
    with pytest.raises(RuntimeError, match="killed"):
        fit(scenes, rows, tmp_path / "a", config, progress=False, callbacks=[KillAtEpoch(1)])
    copy = tmp_path / "copy"
    shutil.copytree(tmp_path / "a", copy, symlinks=links != "dereferenced")
    if links == "dangling":
        last = copy / "checkpoints" / "last.ckpt"
        last.unlink()
        last.symlink_to(tmp_path / "gone" / "checkpoints" / "epoch=0-step=5.ckpt")
    for kill_at, expected_start in ((2, 1), (3, 2)):
        started = FirstEpoch()
        with pytest.raises(RuntimeError, match="killed"):
            fit(
                scenes,
                rows,
                copy,
                resume=True,
                progress=False,
                callbacks=[started, KillAtEpoch(kill_at)],
            )
        assert started.first == expected_start  # continued, never from epoch 0
        names = sorted(p.name for p in (copy / "checkpoints").iterdir())
        assert names == [f"epoch={kill_at - 1}-step={5 * kill_at}.ckpt", "last.ckpt"]
        assert os.readlink(copy / "checkpoints" / "last.ckpt") == names[0]
    assert fit(scenes, rows, copy, resume=True, progress=False) == straight
    w1 = torch.load(tmp_path / "straight" / "model.pt", weights_only=True)
    w2 = torch.load(copy / "model.pt", weights_only=True)
    assert all(torch.equal(w1[k], w2[k]) for k in w1)
    assert sorted(p.name for p in (tmp_path / "a" / "checkpoints").iterdir()) == [
        "epoch=0-step=5.ckpt",
        "last.ckpt",
    ]  # the original is untouched


def test_resuming_with_another_models_checkpoint_is_one_line(tmp_path):
    scenes, rows = data()
    other = replace(STATE_ONLY, model=ModelConfig(encoder="none", hidden=(32, 32)))
    for name, config in (("run", STATE_ONLY), ("other", other)):
        with pytest.raises(RuntimeError, match="killed"):
            fit(scenes, rows, tmp_path / name, config, progress=False, callbacks=[KillAtEpoch(1)])
    checkpoint = tmp_path / "run" / "checkpoints" / "epoch=0-step=5.ckpt"
    shutil.copy(tmp_path / "other" / "checkpoints" / "epoch=0-step=5.ckpt", checkpoint)
    before = snapshot(tmp_path / "run")
    with pytest.raises(RacbfError) as err:
        fit(scenes, rows, tmp_path / "run", resume=True, progress=False)
    features = GammaNet(STATE_ONLY.model, 6).head[0].in_features
    assert str(err.value) == (
        f"{checkpoint}: the checkpoint does not match the run's model and config.yaml (tensor "
        f"'net.head.0.weight' has shape (32, {features}), the configured network needs "
        f"(128, {features})); it belongs to another run: start a new one or restore this "
        "run's checkpoints"
    )
    assert snapshot(tmp_path / "run") == before
    checkpoint.write_bytes(b"PK not a checkpoint")
    with pytest.raises(RacbfError) as err:
        fit(scenes, rows, tmp_path / "run", resume=True, progress=False)
    assert str(err.value).startswith(f"{checkpoint}: not a readable training checkpoint (")
    assert "\n" not in str(err.value)
