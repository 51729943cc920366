"""TrainConfig YAML loading (racbf.learn.config)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from racbf.errors import RacbfError
from racbf.learn.config import (
    TrainConfig,
    config_to_yaml,
    every_user_data,
    load_train_config,
    preset_for,
)


def test_defaults_and_paper_preset():
    cfg = TrainConfig()
    assert cfg.model.hidden == (128, 128) and cfg.model.negative_slopes == (0.1, 0.01)
    assert (cfg.loss.lambda1, cfg.loss.lambda2, cfg.loss.lambda3, cfg.loss.alpha) == (
        1,
        10,
        0.0025,
        0.5,
    )
    assert (cfg.barrier.horizon, cfg.barrier.d_min) == (1.0, 0.4)
    assert cfg.accelerator == "cpu" and cfg.raster.size_px == 64
    assert (cfg.model.encoder, cfg.model.lane_features, cfg.model.type_features) == (
        "none",
        True,
        False,
    )
    assert (cfg.epochs, cfg.step_stride, cfg.steps_per_batch) == (4, 5, 8)
    paper = TrainConfig.paper()
    assert paper.model.encoder == "resnet18" and paper.raster.size_px == 224
    assert paper.model.feature_dim == 256 and not paper.model.lane_features
    assert paper.loss.lambda3 == 0.01


def test_yaml_round_trip_and_partial_file(tmp_path):
    file = tmp_path / "c.yaml"
    file.write_text(config_to_yaml(TrainConfig.paper()))
    assert load_train_config(file) == TrainConfig.paper()
    file.write_text("epochs: 3\nmodel:\n  encoder: none\nloss: {lambda0: 0.5}\n")
    cfg = load_train_config(file)
    assert (cfg.epochs, cfg.model.encoder, cfg.loss.lambda0) == (3, "none", 0.5)
    assert cfg.loss.lambda2 == 10.0  # untouched default
    file.write_text("")
    assert load_train_config(file) == TrainConfig()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("epochz: 3\n", "unknown key 'epochz'"),
        ("model: {encoderr: none}\n", "unknown key 'model.encoderr'"),
        ("epochs: three\n", "'epochs': expected int"),
        ("loss: {lambda1: [1]}\n", "'loss.lambda1': expected float"),
        ("model: {hidden: [1, 2, 3]}\n", "negative_slopes"),
        ("model: {encoder: vit}\n", "encoder must be one of"),
        ("model: [1, 2]\n", "'model': expected a mapping"),
        ("epochs: 0\n", "epochs"),
        ("balance_power: 1.5\n", "balance_power must lie in \\[0, 1\\]"),
        ("num_workers: 100000\n", "num_workers must be ≤ 64 \\(DataLoader worker processes\\)"),
        ("epochs: [\n", "not a readable YAML file"),
    ],
)
def test_bad_files_name_the_file_and_key(tmp_path, text, message):
    file = tmp_path / "bad.yaml"
    file.write_text(text)
    with pytest.raises(RacbfError, match=message) as err:
        load_train_config(file)
    assert str(err.value).startswith(str(file)) and "\n" not in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(RacbfError, match="not found"):
        load_train_config(tmp_path / "nope.yaml")


def test_old_names_are_the_generic_mechanism():
    import racbf.config
    import racbf.learn.config

    assert racbf.learn.config.config_from_mapping is racbf.config.config_from_mapping
    assert racbf.learn.config.config_to_yaml is racbf.config.config_to_yaml


@pytest.mark.parametrize(
    ("text", "key", "value"),
    [
        ("learning_rate: .nan\n", "learning_rate", "nan"),
        ("val_fraction: .inf\n", "val_fraction", "inf"),
        ("raster_cache_mb: -.inf\n", "raster_cache_mb", "-inf"),
        ("loss: {alpha: .nan}\n", "loss.alpha", "nan"),
        ("model: {negative_slopes: [0.1, .inf]}\n", "model.negative_slopes[1]", "inf"),
        ("raster: {agent_offset: [.nan, 0.5]}\n", "raster.agent_offset[0]", "nan"),
        ("barrier: {horizon: .inf}\n", "barrier.horizon", "inf"),
    ],
)
def test_non_finite_numbers_in_a_file(tmp_path, text, key, value):
    file = tmp_path / "run.yaml"
    file.write_text(text)
    with pytest.raises(RacbfError) as err:
        load_train_config(file)
    assert str(err.value) == f"{file}: '{key}': must be a finite number, got {value}"


def test_configs_built_in_python_are_checked_too():
    import math

    from racbf.barrier import BarrierConfig
    from racbf.data.raster import RasterConfig
    from racbf.learn.loss import LossConfig
    from racbf.learn.model import ModelConfig

    non_finite = [
        (lambda: TrainConfig(learning_rate=math.nan), "TrainConfig: 'learning_rate'"),
        (lambda: TrainConfig(weight_decay=math.inf), "TrainConfig: 'weight_decay'"),
        (lambda: LossConfig(lambda1=math.inf), "LossConfig: 'lambda1'"),
        (lambda: ModelConfig(position_scale=math.nan), "ModelConfig: 'position_scale'"),
        (lambda: ModelConfig(negative_slopes=(0.1, math.nan)), "ModelConfig: 'negative_slopes[1]'"),
        (lambda: RasterConfig(resolution_m_per_px=math.inf), "RasterConfig: 'resolution_m_per_px'"),
        (lambda: BarrierConfig(softmin_kappa=math.nan), "BarrierConfig: 'softmin_kappa'"),
    ]
    for build, start in non_finite:
        with pytest.raises(RacbfError) as err:
            build()
        assert str(err.value).startswith(f"{start}: must be a finite number")
    out_of_range = [
        (lambda: TrainConfig(epochs=0), "epochs must be ≥ 1, got 0"),
        (lambda: TrainConfig(learning_rate=0.0), "learning_rate must be > 0"),
        (lambda: TrainConfig(lr_schedule="linear"), "lr_schedule must be one of"),
        (lambda: TrainConfig(checkpoint_every_steps=-1), "checkpoint_every_steps must be ≥ 0"),
        (lambda: TrainConfig(raster_cache_mb=-1.0), "raster_cache_mb must be ≥ 0"),
        (lambda: TrainConfig(accelerator=""), "non-empty"),
        (lambda: RasterConfig(channels=()), "at least one"),
        (lambda: RasterConfig(channels=("drivable", "drivable")), "distinct"),
        (lambda: RasterConfig(agent_offset=(1.5, 0.5)), "agent_offset"),
        (lambda: RasterConfig(map_supersample=0), "map_supersample"),
    ]
    for build, message in out_of_range:
        with pytest.raises(ValueError, match=message):
            build()


def test_every_user_preset_is_chosen_by_the_prepared_pairs():
    vehicles = {"theta_max_deg": 100.0, "radius": 30.0, "vehicles_only": True}
    every = TrainConfig.every_user()
    assert every.model.type_features and not every.model.interaction_features
    assert every.loss.lambda0 == 2 * every.loss.lambda3 == 0.005 and every.epochs == 12
    assert every.type_pair_minimum() == 400 and every.lr_schedule == "cosine"
    # only the model, the norm weight, the epochs and the schedule differ from the vehicle default
    default = TrainConfig()
    assert default.lr_schedule == "constant"
    alike = replace(every, model=default.model, loss=default.loss, epochs=4, lr_schedule="constant")
    assert alike == default
    assert replace(every.loss, lambda0=0.0) == default.loss
    assert preset_for([vehicles]) == TrainConfig() == preset_for([{}])
    assert preset_for([vehicles, {**vehicles, "vehicles_only": False}]) == every
    assert preset_for([{**vehicles, "theta_max_deg": 180.0}]) == every
    assert not every_user_data({**vehicles, "theta_max_deg": 60.0})


def test_cli_train_without_config_uses_the_preset_of_the_data(tmp_path):
    from racbf.data.prepared import save_prepared
    from tests.learn.test_train import cli, scenes_and_rows

    scenes, _ = scenes_and_rows()
    every = {"theta_max_deg": 180.0, "radius": 30.0, "vehicles_only": False}
    save_prepared(scenes, tmp_path / "every", pairs_options=every)
    save_prepared(scenes, tmp_path / "vehicles")
    for name, expected in (("every", TrainConfig.every_user()), ("vehicles", TrainConfig())):
        run = tmp_path / f"run_{name}"
        done = cli("train", "--data", str(tmp_path / name), "--out", str(run), "--epochs", "1")
        assert done.returncode == 0, done.stderr
        assert load_train_config(run / "config.yaml") == replace(expected, epochs=1)
