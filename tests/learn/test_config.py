"""TrainConfig YAML loading (racbf.learn.config)."""

from __future__ import annotations

import pytest

from racbf.errors import RacbfError
from racbf.learn.config import TrainConfig, config_to_yaml, load_train_config


def test_defaults_and_paper_preset():
    cfg = TrainConfig()
    assert cfg.model.hidden == (128, 128) and cfg.model.negative_slopes == (0.1, 0.01)
    assert (cfg.loss.lambda1, cfg.loss.lambda2, cfg.loss.lambda3, cfg.loss.alpha) == (1, 10, 0.01,
                                                                                      0.5)
    assert (cfg.barrier.horizon, cfg.barrier.d_min) == (1.0, 0.4)
    assert cfg.accelerator == "cpu" and cfg.raster.size_px == 64
    paper = TrainConfig.paper()
    assert paper.model.encoder == "resnet18" and paper.raster.size_px == 224
    assert paper.model.feature_dim == 256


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


@pytest.mark.parametrize(("text", "message"), [
    ("epochz: 3\n", "unknown key 'epochz'"),
    ("model: {encoderr: none}\n", "unknown key 'model.encoderr'"),
    ("epochs: three\n", "'epochs': expected int"),
    ("loss: {lambda1: [1]}\n", "'loss.lambda1': expected float"),
    ("model: {hidden: [1, 2, 3]}\n", "negative_slopes"),
    ("model: {encoder: vit}\n", "encoder must be one of"),
    ("model: [1, 2]\n", "model: expected a mapping"),
    ("epochs: 0\n", "epochs"),
    ("epochs: [\n", "not a readable YAML file"),
])
def test_bad_files_name_the_file_and_key(tmp_path, text, message):
    file = tmp_path / "bad.yaml"
    file.write_text(text)
    with pytest.raises(RacbfError, match=message) as err:
        load_train_config(file)
    assert str(err.value).startswith(str(file)) and "\n" not in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(RacbfError, match="not found"):
        load_train_config(tmp_path / "nope.yaml")
