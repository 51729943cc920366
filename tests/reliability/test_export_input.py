"""Hostile exports and runs: `racbf export` and racbf.load_gamma_model refuse with one line.

A tampered ``gamma.onnx``, a broken ``model.json``, features of the wrong shape and a folder
that is neither an export nor a run are each a :class:`RacbfError` naming the file; the CLI
exits 1 with one line and leaves ``--out`` as it was.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import racbf
from racbf.errors import RacbfError
from racbf.learn.config import TrainConfig
from tests.learn.test_export import seeded_run

CLI = [sys.executable, "-m", "racbf.cli"]


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=300, check=False)


def one_line(done: subprocess.CompletedProcess) -> str:
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1 and len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    return lines[0]


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    """(run folder, export folder) of a seeded state-only run."""
    root = tmp_path_factory.mktemp("export")
    run = seeded_run(root / "run", TrainConfig())
    done = cli("export", "--model", str(run), "--out", str(root / "out"))
    assert done.returncode == 0, done.stderr
    return run, root / "out"


@pytest.fixture
def copy(export, tmp_path) -> Path:
    """A fresh copy of the export folder to damage."""
    return Path(shutil.copytree(export[1], tmp_path / "copy"))


def refusal(folder: Path) -> str:
    with pytest.raises(RacbfError) as err:
        racbf.load_gamma_model(folder)
    message = str(err.value)
    assert "\n" not in message
    return message


def test_a_tampered_graph_is_refused(copy):
    data = bytearray((copy / "gamma.onnx").read_bytes())
    data[-5] ^= 0x01
    (copy / "gamma.onnx").write_bytes(bytes(data))
    message = refusal(copy)
    assert str(copy / "gamma.onnx") in message and "sha256" in message


def test_a_graph_replaced_with_its_digest_updated_must_still_load_as_onnx(copy):
    garbage = b"not an onnx graph"
    (copy / "gamma.onnx").write_bytes(garbage)
    manifest = json.loads((copy / "model.json").read_text())
    manifest["sha256"]["gamma.onnx"] = hashlib.sha256(garbage).hexdigest()
    (copy / "model.json").write_text(json.dumps(manifest))
    message = refusal(copy)
    assert str(copy / "gamma.onnx") in message and "not a loadable ONNX model" in message


@pytest.mark.parametrize(
    ("damage", "expected"),
    [
        (lambda m: "{ not json", "not a JSON file"),
        (lambda m: json.dumps({**m, "format": "other/9"}), "not a racbf export manifest"),
        (lambda m: json.dumps({k: v for k, v in m.items() if k != "sha256"}), "'sha256'"),
        (lambda m: json.dumps({**m, "features": {**m["features"], "size": 99}}), "features.size"),
        (
            lambda m: json.dumps({**m, "features": {**m["features"], "names": ["x"] * 10_000}}),
            "features.names",
        ),
        (
            lambda m: json.dumps({**m, "features": {**m["features"], "speed_scale": -1}}),
            "speed_scale",
        ),
        (lambda m: " " * (2 << 20), "larger than"),
    ],
    ids=["not-json", "format", "no-digests", "size", "too-many-names", "scale", "huge"],
)
def test_a_broken_manifest_is_refused(copy, damage, expected):
    manifest = json.loads((copy / "model.json").read_text())
    (copy / "model.json").write_text(damage(manifest))
    message = refusal(copy)
    assert str(copy / "model.json") in message and expected in message


def test_a_manifest_whose_width_disagrees_with_the_graph_is_refused(copy):
    manifest = json.loads((copy / "model.json").read_text())
    names = manifest["features"]["names"][:-1]
    manifest["features"].update(names=names, size=len(names))
    (copy / "model.json").write_text(json.dumps(manifest))
    message = refusal(copy)
    assert str(copy / "gamma.onnx") in message and "width" in message


def test_features_of_the_wrong_shape_or_value_are_refused(export):
    model = racbf.load_gamma_model(export[1])
    width = model.spec.size
    for f_i, f_j, expected in (
        (np.zeros((3, width + 1)), np.zeros((3, width + 1)), f"[P, {width}]"),
        (np.zeros(width), np.zeros(width), f"[P, {width}]"),
        (np.zeros((3, width)), np.zeros((2, width)), "differ in pairs"),
        (np.full((3, width), np.nan), np.zeros((3, width)), "non-finite"),
    ):
        with pytest.raises(RacbfError, match=expected.replace("[", r"\[")):
            model(f_i, f_j)


def test_a_folder_that_is_neither_is_refused(tmp_path):
    assert "neither an export" in refusal(tmp_path)
    assert "not a folder" in refusal(tmp_path / "missing")


def test_cli_refusals_leave_out_as_it_was(export, tmp_path):
    run, _ = export
    line = one_line(
        cli("export", "--model", str(tmp_path / "nothing"), "--out", str(tmp_path / "o"))
    )
    assert str(tmp_path / "nothing") in line
    assert not (tmp_path / "o").exists()
    occupied = tmp_path / "occupied"
    occupied.mkdir()
    (occupied / "keep.txt").write_text("mine")
    line = one_line(cli("export", "--model", str(run), "--out", str(occupied)))
    assert "--overwrite" in line and (occupied / "keep.txt").read_text() == "mine"
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    line = one_line(cli("export", "--model", str(run), "--out", str(run), "--overwrite"))
    assert "input" in line and {p.name: p.read_bytes() for p in run.iterdir()} == before
    (tmp_path / "nan").mkdir()
    (tmp_path / "nan" / "config.yaml").write_text((run / "config.yaml").read_text())
    (tmp_path / "nan" / "model.pt").write_bytes(b"\x00" * 64)
    digest = hashlib.sha256(b"\x00" * 64).hexdigest()  # its checksum holds: what fails is the file
    (tmp_path / "nan" / "model.pt.sha256").write_text(f"{digest}  model.pt\n")
    line = one_line(cli("export", "--model", str(tmp_path / "nan"), "--out", str(tmp_path / "o")))
    assert str(tmp_path / "nan" / "model.pt") in line and not (tmp_path / "o").exists()


def test_an_export_whose_training_config_disagrees_is_refused_by_the_predictor(copy):
    from racbf.learn.annotate import SceneGamma
    from racbf.learn.deploy import load_gamma_model

    manifest = json.loads((copy / "model.json").read_text())
    manifest["train"]["model"]["lane_features"] = False
    (copy / "model.json").write_text(json.dumps(manifest))
    with pytest.raises(RacbfError, match="do not match") as err:
        SceneGamma(load_gamma_model(copy))
    assert str(copy / "model.json") in str(err.value) and "\n" not in str(err.value)
    del manifest["train"]
    (copy / "model.json").write_text(json.dumps(manifest))
    with pytest.raises(RacbfError, match="'train'"):
        SceneGamma(load_gamma_model(copy))
