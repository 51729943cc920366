"""A folder with one good and one corrupt recording: the good one is read, the bad one is
skipped with one line naming it, and the commands exit 1 at the end saying how many."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from racbf.data import load_scenes
from racbf.data.skipped import counting
from tests.data.av2_files import write_scenario
from tests.data.test_commonroad import write_xml
from tests.data.test_csv import good_rows, write
from tests.data.test_scenarionet import scene_dict, write_pickle
from tests.reliability.test_commonroad_input import good_text

CLI = [sys.executable, "-m", "racbf.cli"]


def good_and_bad(source: str, folder: Path) -> tuple[Path, Path]:
    """(good recording, corrupt recording) of ``source`` written under ``folder``."""
    if source == "scenarionet":
        good = write_pickle(folder / "b_good.pkl", scene_dict())
        bad = folder / "a_bad.pkl"  # read first: `racbf evaluate --scenarios 1` reaches it
        bad.write_bytes(b"not a pickle")
    elif source == "csv":
        good = write(folder, good_rows(), "vehicle_tracks_000.csv")
        bad = write(folder, ["1,1,100,car,1,2"], "vehicle_tracks_001.csv")
    elif source == "commonroad":
        good = write_xml(folder / "a_good.xml", good_text())
        bad = write_xml(folder / "b_bad.xml", "<commonRoad benchmarkID='x'><lanelet")
    else:
        pytest.importorskip("av2")
        good = write_scenario(folder / "good")
        bad = folder / "zz" / "scenario_bad.parquet"
        bad.parent.mkdir()
        bad.write_bytes(b"PAR1 not parquet")
    return good, bad


@pytest.mark.parametrize("source", ["scenarionet", "csv", "commonroad", "av2"])
def test_every_source_skips_a_bad_file_of_a_folder_with_one_line(tmp_path, caplog, source):
    folder = tmp_path / "data"
    good, bad = good_and_bad(source, folder)
    alone = [s.scene_id for s in load_scenes(source, str(good), window_s=0)]
    caplog.clear()
    with caplog.at_level(logging.WARNING), counting() as skipped:
        scenes = load_scenes(source, str(folder), window_s=0)
    assert [s.scene_id for s in scenes] == alone and alone
    (message,) = skipped.messages
    assert str(bad) in message and "\n" not in message
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [f"{message} (file skipped)"]


def state_only_run(root: Path) -> Path:
    """A RUN directory with an untrained state-only γ network (the real loading path)."""
    from racbf.learn.checkpoint import save_state_dict
    from racbf.learn.config import TrainConfig, config_to_yaml
    from racbf.learn.model import GammaNet, ModelConfig

    run = root / "run"
    run.mkdir()
    config = TrainConfig(model=ModelConfig(encoder="none"))
    torch.manual_seed(0)
    save_state_dict(GammaNet(config.model, len(config.raster.channels)), run / "model.pt")
    (run / "config.yaml").write_text(config_to_yaml(config))
    violation = {"worst_case": 0.4, "even_split": 0.1, "learned": 0.09}
    (run / "metrics.json").write_text(json.dumps({"validation_constraint_violation": violation}))
    return run


def test_the_commands_write_the_good_outputs_then_exit_1_with_the_count(tmp_path):
    """``racbf data prepare``, ``racbf data show``, ``racbf responsibility`` and ``racbf
    evaluate`` as a user runs them on a ScenarioNet folder (all at once: each starts torch)."""
    folder = tmp_path / "data"
    _, bad = good_and_bad("scenarionet", folder)
    run = state_only_run(tmp_path)
    source = ["--source", "scenarionet", "--path", str(folder)]
    commands = {
        "prepare": ["data", "prepare", *source, "--out", str(tmp_path / "prepared")],
        "show": ["data", "show", *source, "--out", str(tmp_path / "scene.png")],
        "responsibility": [
            "responsibility",
            "--model",
            str(run),
            *source,
            "--out",
            str(tmp_path / "r.csv"),
        ],
        "evaluate": [
            "evaluate",
            *source,
            "--scenarios",
            "1",
            "--methods",
            "none",
            "--gifs",
            "0",
            "--out",
            str(tmp_path / "E"),
        ],
    }
    procs = {
        name: subprocess.Popen(
            [*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for name, args in commands.items()
    }
    for name, proc in procs.items():
        _, stderr = proc.communicate(timeout=600)
        lines = stderr.strip().splitlines()
        assert proc.returncode == 1, (name, stderr)
        (named,) = [line for line in lines if str(bad) in line]
        assert named.endswith("(file skipped)") and "Traceback" not in stderr, (name, stderr)
        assert lines[-1].startswith("racbf: error: 1 recording(s) could not be read"), stderr
    summary = json.loads((tmp_path / "prepared" / "summary.json").read_text())
    assert summary["scenes"] >= 1
    assert (tmp_path / "scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = (tmp_path / "r.csv").read_text().splitlines()
    assert rows[0].startswith("scene_id,") and len(rows) > 1
    closed = json.loads((tmp_path / "E" / "closed_loop.json").read_text())
    assert closed["scenarios"] == 1
