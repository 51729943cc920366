"""``racbf forensics`` end to end: CSV log -> forensics.json and one figure per crash."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch

from racbf.atomic import output_dir
from racbf.forensics import even_split
from racbf.pipelines.forensics import ForensicsConfig, run_forensics
from tests.forensics.scenes import no_crash, pull_out, rear_end, write_interaction_csv

PNG = b"\x89PNG\r\n\x1a\n"


def run_cli(monkeypatch, *args: str) -> int:
    from racbf.cli import main

    monkeypatch.setattr(sys, "argv", ["racbf", *args])
    with pytest.raises(SystemExit) as exit_info:
        main()
        raise SystemExit(0)
    return int(exit_info.value.code or 0)


@pytest.fixture(scope="module")
def state_only_run(tmp_path_factory):
    """A RUN directory with an untrained state-only γ network (the real loading path)."""
    from racbf.learn.checkpoint import save_state_dict
    from racbf.learn.config import TrainConfig, config_to_yaml
    from racbf.learn.model import GammaNet, ModelConfig

    run = tmp_path_factory.mktemp("run")
    config = TrainConfig(model=ModelConfig(encoder="none"))
    torch.manual_seed(0)
    save_state_dict(GammaNet(config.model, len(config.raster.channels)), run / "model.pt")
    (run / "config.yaml").write_text(config_to_yaml(config))
    return run


def test_forensics_command_on_a_csv_log(tmp_path, monkeypatch, state_only_run, capsys):
    log = tmp_path / "pull_out.csv"
    write_interaction_csv(pull_out(), log)
    out = tmp_path / "F"
    for model in ("even-split", str(state_only_run)):
        code = run_cli(
            monkeypatch,
            "forensics",
            "--model",
            model,
            "--source",
            "csv",
            "--path",
            str(log),
            "--out",
            str(out),
            "--no-progress",
            *(["--overwrite"] if out.exists() else []),
        )
        assert code == 0
        result = json.loads((out / "forensics.json").read_text())
        assert len(result["crashes"]) == 1
        crash = result["crashes"][0]
        assert crash["scene"] == "pull_out" and crash["agents"] == ["1", "2"]
        assert crash["time"] == pytest.approx(3.3, abs=0.15)
        for key in ("culpable", "gamma", "violation", "rss", "margin", "reasoning", "even_split"):
            assert key in crash
        assert set(crash["gamma"]) == {"1", "2"} and len(crash["gamma"]["1"]) == 30
        assert crash["even_split"]["culpable"] == "2"  # the car pulling out (fitted inputs)
        assert crash["rss"]["applicable"] and crash["rss"]["responsible"] == "2"
        assert (out / crash["figure"]).read_bytes()[:8] == PNG
    assert "1 crash(es)" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["F", "pull_out.csv"]  # no debris


def test_bad_model_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    log = tmp_path / "log.csv"
    write_interaction_csv(no_crash(), log)
    code = run_cli(
        monkeypatch,
        "forensics",
        "--model",
        str(tmp_path / "missing"),
        "--source",
        "csv",
        "--path",
        str(log),
        "--out",
        str(tmp_path / "F"),
    )
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "missing: not a folder" in err
    assert not (tmp_path / "F").exists()


def test_failed_run_leaves_nothing_behind(tmp_path):
    def failing(scene, t_idx, i_idx, j_idx):
        if scene.scene_id == "pull_out":  # the first scene's crash and figure are done by then
            raise RuntimeError("model failed")
        return even_split(scene, t_idx, i_idx, j_idx)

    out = tmp_path / "F"
    with pytest.raises(RuntimeError), output_dir(out) as staging:
        run_forensics([rear_end(), pull_out()], failing, ForensicsConfig(), staging, progress=False)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_no_crash_writes_an_empty_list(tmp_path):
    with output_dir(tmp_path / "F") as staging:
        result = run_forensics([no_crash()], even_split, ForensicsConfig(), staging, progress=False)
    assert result["crashes"] == []
    assert json.loads((tmp_path / "F" / "forensics.json").read_text())["crashes"] == []
    assert np.isclose(result["window_s"], 3.0)
