"""``racbf data prepare`` / ``racbf data show`` end to end, as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from racbf.data import load_prepared
from tests.data.test_csv import good_rows, write

CLI = [sys.executable, "-c", "from racbf.cli import main; main()"]


def run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, *args], check=False, capture_output=True, text=True, cwd=cwd, timeout=120
    )


@pytest.fixture
def tracks(tmp_path):
    return write(tmp_path / "tracks", good_rows())


def test_prepare_writes_a_loadable_dataset(tmp_path, tracks):
    out = tmp_path / "prepared"
    done = run(
        "data",
        "prepare",
        "--source",
        "csv",
        "--path",
        str(tracks.parent),
        "--out",
        str(out),
        "-o",
        "scene_length_s=10",
        "--radius",
        "40",
    )
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    scenes = load_prepared(out)
    assert summary["scenes"] == len(scenes) == 2 and summary["source"] == "csv"
    assert summary["pairs"] > 0 and summary["pairs_options"]["radius"] == 40.0
    assert summary["options"]["scene_length_s"] == 10 and summary["options"]["fit"]["degree"] == 3
    assert f"prepared {out}: 2 scenes" in done.stdout
    again = run("data", "prepare", "--source", "csv", "--path", str(tracks), "--out", str(out))
    assert again.returncode == 1 and "exists and is not empty" in again.stderr


#: a "billion laughs" value: 9 levels of 9 aliases each, 9**9 nodes once expanded
ALIAS_BOMB = (
    "["
    + ", ".join(
        [f"&a0 [{', '.join(['x'] * 9)}]"]
        + [f"&a{k} [{', '.join([f'*a{k - 1}'] * 9)}]" for k in range(1, 9)]
    )
    + "]"
)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--source", "kitti"], "unknown data source 'kitti'"),
        (["--source", "csv", "-o", "colour=red"], "unexpected keyword argument 'colour'"),
        (["--source", "csv", "-o", "novalue"], "expected KEY=VALUE"),
        (["--source", "csv", "--workers", "0"], "--workers must be at least 1, got 0"),
        (["--source", "csv", "-o", "x=" + ALIAS_BOMB], "-o x: not a readable YAML file"),
        (["--source", "csv", "-o", "x=" + "[" * 5000], "-o x: not a readable YAML file"),
    ],
)
def test_prepare_errors_are_one_line(tmp_path, tracks, args, message):
    out = tmp_path / "prepared"
    done = run("data", "prepare", "--path", str(tracks), "--out", str(out), *args)
    assert done.returncode == 1
    assert message in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_bad_file_leaves_nothing_written(tmp_path):
    rows = good_rows()
    rows[40] = rows[40].replace(",car,", ",car,").replace("4.5,1.8", "-4.5,1.8")
    bad = write(tmp_path / "tracks", rows)
    out = tmp_path / "prepared"
    done = run("data", "prepare", "--source", "csv", "--path", str(bad), "--out", str(out))
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert f"{bad}: row 42, column 'length': must be positive" in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tracks"]


def test_show_draws_a_png(tmp_path, tracks):
    png = tmp_path / "fig" / "scene.png"
    done = run("data", "show", "--source", "csv", "--path", str(tracks), "--out", str(png))
    assert done.returncode == 0, done.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    missing = run(
        "data", "show", "--source", "csv", "--path", str(tracks), "--out", str(png), "--scene", "5"
    )
    # frames 1-199 at 10 Hz span 19.8 s: 10 s windows start at 0, 5 and 9.8 s
    assert missing.returncode == 1 and "--scene 5: the source has 3 scene(s)" in missing.stderr
