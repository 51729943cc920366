"""Parallel and resumable ``racbf data prepare`` (:mod:`racbf.pipelines.prepare`): the same
bytes whatever the number of workers, and an interrupted run resumes where it stopped.

Inputs are folders of symlinks to files of the shared data (never copies)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from racbf.data import load_scenes, save_prepared
from racbf.data.fitting import FitConfig
from racbf.data.loader import RECORDINGS, SOURCES, recordings, register_source
from racbf.data.skipped import counting
from racbf.data.sources.commonroad import load_commonroad_scenes
from racbf.errors import RacbfError
from racbf.pipelines.prepare import run_prepare

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
# short CommonRoad scenarios (< 10 s: one scene each), two formats (2018b, 2020a)
CR_FILES = (
    "USA_US101/USA_US101-8_3_T-1.xml",
    "DEU_LocationALower/DEU_LocationALower-11_10_T-1.xml",
    "USA_US101/USA_US101-22_2_T-1.xml",
    "USA_US101/USA_US101-8_2_T-1.xml",
)
PAIRS = {"theta_max_deg": 100.0, "radius": 30.0, "vehicles_only": True}
LOADS, STOP_AT, STOP_HOW = "RACBF_TEST_LOADS", "RACBF_TEST_STOP_AT", "RACBF_TEST_STOP_HOW"


def shared(sub: str) -> Path:
    if not (SHARED / sub).exists():
        pytest.skip(f"shared data not found at {SHARED / sub}")
    return SHARED / sub


def linked(folder: Path, files: list[Path]) -> Path:
    """A folder of symlinks to ``files`` (the shared data is never copied)."""
    folder.mkdir(parents=True)
    for file in files:
        (folder / file.name).symlink_to(file.resolve())
    return folder


def commonroad_folder(tmp_path: Path, count: int = 4) -> Path:
    return linked(tmp_path / "input", [shared("commonroad") / f for f in CR_FILES[:count]])


def prepare(source: str, path: Path | None, out: Path, workers: int = 1, **options) -> dict:
    return run_prepare(
        source,
        None if path is None else str(path),
        out,
        options,
        FitConfig(),
        PAIRS,
        False,
        progress=False,
        workers=workers,
    )


def reference(source: str, path: Path, out: Path) -> dict[str, bytes]:
    """The prepared directory of the whole path loaded at once, without the pipeline (its
    scenes, then the pair samples of them)."""
    from racbf.pipelines.prepare import write_pair_samples

    scenes = load_scenes(source, str(path), fit=FitConfig())
    options = {"fit": asdict(FitConfig())}
    summary = save_prepared(
        scenes, out, source=source, path=str(path), options=options, pairs_options=PAIRS
    )
    write_pair_samples(out, summary)
    return contents(out)


def contents(folder: Path) -> dict[str, bytes]:
    return {str(f.relative_to(folder)): f.read_bytes() for f in folder.rglob("*") if f.is_file()}


def dynamic_obstacles(file: Path) -> int:
    """Dynamic obstacles of a scenario, counted in its XML: ``dynamicObstacle`` (2020a) or
    ``obstacle`` with role ``dynamic`` (2018b)."""
    root = ET.parse(file).getroot()
    old = [o for o in root.iter("obstacle") if o.findtext("role") == "dynamic"]
    return len(list(root.iter("dynamicObstacle"))) + len(old)


def counted_commonroad(path: str, fit: FitConfig | dict | None = None) -> list:
    """The commonroad source, logging each load to $RACBF_TEST_LOADS; at the file named by
    $RACBF_TEST_STOP_AT it is interrupted (Ctrl-C) or hangs until killed."""
    with open(os.environ[LOADS], "a") as log:
        log.write(Path(path).name + "\n")
    if Path(path).name == os.environ.get(STOP_AT):
        if os.environ.get(STOP_HOW) == "hang":
            time.sleep(120)
        raise KeyboardInterrupt
    return load_commonroad_scenes(path, fit=fit)


def register_counted(name: str) -> None:
    register_source(
        "counted",
        f"{name}:counted_commonroad",
        recordings="racbf.data.sources.commonroad:list_commonroad_recordings",
    )


@pytest.fixture
def counted(tmp_path, monkeypatch):
    """The ``counted`` source; returns the names it loaded so far."""
    log = tmp_path / "loads.txt"
    log.touch()
    monkeypatch.setenv(LOADS, str(log))
    register_counted(__name__)
    yield lambda: log.read_text().split()
    SOURCES.pop("counted", None)
    RECORDINGS.pop("counted", None)


def test_recordings_are_the_files_and_logs(tmp_path):
    cr, sn, av2 = shared("commonroad"), shared("scenarionet"), shared("av2")
    assert recordings("commonroad", str(cr)) == [str(f) for f in sorted(cr.rglob("*.xml"))]
    assert recordings("scenarionet", str(sn)) == [str(f) for f in sorted(sn.rglob("*.pkl"))]
    (mining,) = (av2 / "scenario_mining").glob("*/annotations_with_ego.feather")
    (sensor,) = (av2 / "sensor").glob("*/annotations.feather")
    (scenario,) = (av2 / "motion_forecasting").glob("*/scenario_*.parquet")
    assert recordings("av2", str(av2)) == [str(mining), str(sensor), str(scenario)]
    assert recordings("av2", str(sensor.parent)) == [str(sensor)]
    for name in ("vehicle_tracks_001.csv", "vehicle_tracks_000.csv", "notes.csv"):
        (tmp_path / name).touch()
    assert recordings("csv", str(tmp_path)) == [
        str(tmp_path / "vehicle_tracks_000.csv"),
        str(tmp_path / "vehicle_tracks_001.csv"),
    ]
    assert recordings("sim", None) == [None]
    with pytest.raises(RacbfError, match="no such file"):
        recordings("commonroad", str(cr / "missing"))


def test_serial_prepare_equals_loading_the_whole_folder(tmp_path):
    pickles = sorted(shared("scenarionet").rglob("*.pkl"))[:2]
    folder = linked(tmp_path / "input", pickles)
    summary = prepare("scenarionet", folder, tmp_path / "d")
    assert contents(tmp_path / "d") == reference("scenarionet", folder, tmp_path / "ref")
    assert sum(p["scenes"] for p in summary["per_source"].values()) == summary["scenes"] > 0
    assert all(name.startswith("scenarionet/") for name in summary["per_source"])


def test_two_workers_give_the_same_bytes(tmp_path, caplog):
    folder = commonroad_folder(tmp_path, count=3)
    (folder / "broken.xml").write_text("<commonRoad benchmarkID='x'><lanelet")  # skipped
    serial = prepare("commonroad", folder, tmp_path / "d1")
    assert "broken.xml" in caplog.text and "(file skipped)" in caplog.text
    parallel = prepare("commonroad", folder, tmp_path / "d2", workers=2)
    assert parallel == serial
    files = contents(tmp_path / "d1")
    assert contents(tmp_path / "d2") == files
    assert reference("commonroad", folder, tmp_path / "ref") == files
    good = sorted(shared("commonroad") / f for f in CR_FILES[:3])
    ids = [ET.parse(f).getroot().get("benchmarkID") for f in sorted(good, key=lambda f: f.name)]
    assert [f["scene_id"] for f in serial["files"]] == ids
    assert serial["agents"] == sum(dynamic_obstacles(f) for f in good)
    assert sorted(files) == [
        "samples/00000.npy",
        "samples/manifest.json",
        "scenes/00000.npz",
        "scenes/00001.npz",
        "scenes/00002.npz",
        "summary.json",
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d1", "d2", "input", "ref"]


def test_two_workers_give_the_same_bytes_on_sim(tmp_path):
    prepare("sim", None, tmp_path / "d1", num_scenes=2, duration_s=3.0)
    prepare("sim", None, tmp_path / "d2", workers=2, num_scenes=2, duration_s=3.0)
    assert contents(tmp_path / "d1") == contents(tmp_path / "d2")
    assert json.loads((tmp_path / "d1" / "summary.json").read_text())["scenes"] == 2


def test_a_bad_file_of_a_folder_is_skipped_and_counted_given_alone_it_ends_the_run(
    tmp_path, caplog
):
    folder = linked(tmp_path / "input", sorted(shared("scenarionet").rglob("*.pkl"))[:1])
    (folder / "zz_bad.pkl").write_bytes(b"not a pickle")
    with counting() as skipped:
        summary = prepare("scenarionet", folder, tmp_path / "d", workers=2)
    assert summary["scenes"] > 0 and (tmp_path / "d" / "summary.json").is_file()
    (message,) = skipped.messages
    assert str(folder / "zz_bad.pkl") in message and "\n" not in message
    assert [r.getMessage() for r in caplog.records if "zz_bad.pkl" in r.getMessage()] == [
        f"{message} (file skipped)"
    ]
    with pytest.raises(RacbfError, match="zz_bad.pkl") as err:
        prepare("scenarionet", folder / "zz_bad.pkl", tmp_path / "e", workers=2)
    assert "\n" not in str(err.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "input"]


def test_killed_run_resumes_and_skips_done_recordings(tmp_path, counted):
    folder = commonroad_folder(tmp_path)
    names = sorted(p.name for p in folder.iterdir())
    out = tmp_path / "d"
    script = (
        "import importlib.util, sys; from pathlib import Path;"
        "spec = importlib.util.spec_from_file_location(sys.argv[1], sys.argv[2]);"
        "m = importlib.util.module_from_spec(spec); sys.modules[sys.argv[1]] = m;"
        "spec.loader.exec_module(m); m.register_counted(sys.argv[1]);"
        "m.prepare('counted', Path(sys.argv[3]), Path(sys.argv[4]))"
    )
    env = {**os.environ, STOP_AT: names[2], STOP_HOW: "hang"}
    args = [sys.executable, "-c", script, __name__, __file__, str(folder), str(out)]
    with subprocess.Popen(args, env=env, stderr=subprocess.PIPE, text=True) as proc:
        deadline = time.monotonic() + 90
        while names[2] not in counted() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        proc.send_signal(signal.SIGKILL)  # while it prepares the third recording
    staging = tmp_path / ".d.resume"
    assert not out.exists() and (staging / "00001.json").is_file()
    assert not (staging / "00002.json").exists()
    assert counted() == names[:3]
    prepare("counted", folder, out)
    assert counted() == names[:3] + names[2:]  # the rerun loaded only the last two
    assert contents(out) == reference("counted", folder, tmp_path / "ref")  # a clean run
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "input", "loads.txt", "ref"]


def test_half_written_recordings_are_prepared_again(tmp_path, counted, monkeypatch):
    folder = commonroad_folder(tmp_path)
    names = sorted(p.name for p in folder.iterdir())
    out = tmp_path / "d"
    monkeypatch.setenv(STOP_AT, names[2])
    with pytest.raises(KeyboardInterrupt):
        prepare("counted", folder, out)
    staging = tmp_path / ".d.resume"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".d.resume", "input", "loads.txt"]
    record = staging / "00001.json"
    record.write_text(record.read_text()[:40])  # a record cut short
    (staging / "00002").mkdir()
    (staging / "00002" / "0000.npz").write_bytes(b"PK half a file")  # files without a record
    monkeypatch.delenv(STOP_AT)
    prepare("counted", folder, out)
    assert counted() == names[:3] + names[1:]
    assert contents(out) == reference("counted", folder, tmp_path / "ref")  # a clean run


def test_a_different_run_starts_afresh(tmp_path, counted, monkeypatch):
    folder = commonroad_folder(tmp_path, count=3)
    names = sorted(p.name for p in folder.iterdir())
    monkeypatch.setenv(STOP_AT, names[1])
    with pytest.raises(KeyboardInterrupt):
        prepare("counted", folder, tmp_path / "d")
    monkeypatch.delenv(STOP_AT)
    summary = prepare("counted", folder, tmp_path / "d", window_s=5.0)  # other options
    assert counted() == names[:2] + names
    assert summary["options"]["window_s"] == 5.0


def test_a_users_folder_named_like_the_resume_folder_is_never_deleted(tmp_path, counted):
    """``.d.resume`` beside ``--out`` without racbf's manifest is the user's: the run stops with
    one line and leaves it as it was."""
    folder = commonroad_folder(tmp_path, count=2)
    mine = tmp_path / ".d.resume"
    mine.mkdir()
    (mine / "thesis.tex").write_text("my work")
    (mine / "manifest.json").write_text('{"format": "something else"}')
    with pytest.raises(RacbfError, match=r"\.d\.resume: exists and is not a racbf resume folder"):
        prepare("counted", folder, tmp_path / "d")
    assert (mine / "thesis.tex").read_text() == "my work"
    assert not (tmp_path / "d").exists() and counted() == []


def overflowing(path: str | None, fit: FitConfig | dict | None = None) -> list:
    """One scene of finite tracks near the float limit (x from 1e307 m, y = 1e308 m), fitted
    as a source that skips the readers' plausibility bounds would: the fit overflows."""
    from racbf.data.sources import scene_from_tracks

    steps = np.arange(30)
    xy = np.stack([np.stack([1e307 + 1e306 * steps, np.full(30, 1e308)], -1), np.zeros((30, 2))])
    xy[1, :, 0] = steps  # the other car, 1 m per step
    ones = np.ones((2, 30), dtype=bool)
    extents = np.full((2, 2), 2.0)
    return [
        scene_from_tracks("far", 0.1, xy, np.zeros((2, 30)), ones, "ab", ["vehicle"] * 2, extents)
    ]


def test_a_fit_that_overflows_ends_the_run_before_anything_is_written(tmp_path, monkeypatch):
    monkeypatch.setitem(SOURCES, "overflowing", f"{__name__}:overflowing")
    (scene,) = overflowing(None)
    assert not np.isfinite(scene.states[scene.valid]).all()  # what would have been written
    with pytest.raises(RacbfError, match="scene far: the prepared states are not finite"):
        prepare("overflowing", None, tmp_path / "P")
    assert list(tmp_path.iterdir()) == []


def test_an_input_edited_to_the_same_size_and_an_older_date_is_prepared_again(
    tmp_path, counted, monkeypatch
):
    """A recording already prepared, then edited in place (same size, its date set back): the
    rerun prepares it again instead of reusing its stale scene."""
    folder = commonroad_folder(tmp_path, count=3)
    names = sorted(p.name for p in folder.iterdir())
    edited = folder / names[0]
    text = edited.read_text()
    edited.unlink()
    edited.write_text(text)  # a file of its own (the shared data is never written)
    old = 1_500_000_000 * 10**9
    os.utime(edited, ns=(old, old))
    monkeypatch.setenv(STOP_AT, names[1])
    with pytest.raises(KeyboardInterrupt):
        prepare("counted", folder, tmp_path / "d")
    first_id = ET.fromstring(text).get("benchmarkID")
    assert first_id is not None and first_id.endswith("-1")
    edited.write_text(text.replace(f'benchmarkID="{first_id}"', f'benchmarkID="{first_id[:-1]}9"'))
    assert len(edited.read_bytes()) == len(text.encode())
    os.utime(edited, ns=(old - 10**9, old - 10**9))
    monkeypatch.delenv(STOP_AT)
    summary = prepare("counted", folder, tmp_path / "d")
    assert counted() == names[:2] + names  # started afresh: the edited file was read again
    assert summary["files"][0]["scene_id"] == first_id[:-1] + "9"
    assert contents(tmp_path / "d") == reference("counted", folder, tmp_path / "ref")
