"""Bad nuScenes input: each case is one RacbfError line naming the file, never a traceback.

Every case edits one file of the tiny database (:mod:`tests.data.nuscenes_tables`) in
``tmp_path``: the map expansion, a table, or the chains that link the records.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from racbf.data import load_scenes
from racbf.data.sources import nuscenes_db
from racbf.errors import RacbfError
from tests.data.nuscenes_tables import VERSION, write_nuscenes

pytest.importorskip("shapely")

from racbf.data.sources import nuscenes_map

MAP = Path("maps") / "expansion" / "boston-seaport.json"


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return write_nuscenes(tmp_path_factory.mktemp("nuscenes"))


@pytest.fixture
def database(pristine, tmp_path) -> Path:
    root = tmp_path / "db"
    shutil.copytree(pristine, root)
    return root


def edit_json(file: Path, change: Callable[[object], object]) -> Path:
    """Rewrite ``file`` after ``change`` edited its JSON value in place."""
    data = json.loads(file.read_text())
    change(data)
    file.write_text(json.dumps(data))
    return file


def one_line_error(root: Path, file: Path, match: str) -> str:
    with pytest.raises(RacbfError, match=match) as err:
        load_scenes("nuscenes", str(root))
    message = str(err.value)
    assert str(file) in message and "\n" not in message
    return message


def arcline(data: dict, **fields) -> None:
    data["arcline_path_3"]["lc-turn"][0].update(fields)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda d: d.update(version="1.2"), "version '1.2'; 1.3 or later"),
        (lambda d: d.pop("version"), "version '1.0'; 1.3 or later"),
        (lambda d: d.pop("node"), "layer 'node' is not a list"),
        (lambda d: d["polygon"][0]["exterior_node_tokens"].append("nowhere"), "polygon 'p-drive'"),
        (lambda d: d["node"][0].update(x="east"), "polygon 'p-drive'"),
        (
            lambda d: d["drivable_area"][0].update(polygon_tokens=["p-none"]),
            "no polygon record 'p-none'",
        ),
        (lambda d: d["ped_crossing"][0].pop("polygon_token"), "ped_crossing 'pc-1': no polygon"),
        (lambda d: arcline(d, radius=0.0), r"'lc-turn', path 1: 'radius' 0.0"),
        (lambda d: arcline(d, shape="LXR"), r"'shape' 'LXR' is not three"),
        (lambda d: arcline(d, segment_length=[1.0, -2.0, 0.0]), "'segment_length'"),
        (lambda d: arcline(d, start_pose=[1.0, float("nan"), 0.0]), "'start_pose'"),
        (lambda d: arcline(d, segment_length=[0.0, 1e12, 0.0]), "more than 10000 m"),
        (lambda d: d["arcline_path_3"].update({"lc-turn": {"a": 1}}), "not a list of paths"),
    ],
)
def test_bad_map_expansions(database, change, match):
    one_line_error(database, edit_json(database / MAP, change), match)


@pytest.mark.parametrize(
    ("text", "match"), [(b"\xff\x00{", "not valid JSON"), (b"[1, 2]", "not a JSON object")]
)
def test_map_expansion_not_an_object(database, text, match):
    (database / MAP).write_bytes(text)
    one_line_error(database, database / MAP, match)


def test_sizes_are_checked_before_reading(database, monkeypatch):
    """A file over the limit is refused from its size alone (json never sees it)."""
    monkeypatch.setattr(nuscenes_map, "MAX_MAP_BYTES", 100)
    one_line_error(database, database / MAP, "more than the 100 a nuScenes map expansion")
    monkeypatch.setattr(nuscenes_db, "MAX_TABLE_BYTES", 100)
    one_line_error(database, database / VERSION / "category.json", "more than the 100 a nuScenes t")


def test_a_looping_sample_data_chain_is_an_error(database):
    """A sweep whose ``next`` points back would be followed forever."""
    file = database / VERSION / "sample_data.json"
    edit_json(file, lambda r: r[50].update(next=r[10]["token"]))
    one_line_error(database, file, "the chain loops")


def test_a_scene_longer_than_the_bound_is_refused(database):
    """The time grid is sized by the scene's span: 10^7 s would be 10^8 steps per agent."""
    file = database / VERSION / "sample.json"

    def stretch(records):
        last = next(r for r in records if r["token"] == "scene-0001-s19")
        last["timestamp"] += 10**13

    edit_json(file, stretch)
    one_line_error(
        database, file, r"scene scene-0001: 1000000\d\d time steps; a scene has at most 100000"
    )


def test_cli_reports_a_bad_map_in_one_line(database, tmp_path):
    edit_json(database / MAP, lambda d: arcline(d, radius=-1.0))
    done = subprocess.run(
        [sys.executable, "-m", "racbf.cli", "data", "prepare", "--source", "nuscenes"]
        + ["--path", str(database), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1 and len(lines) == 1 and "Traceback" not in done.stderr
    assert str(database / MAP) in lines[0] and "'radius' -1.0" in lines[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("hz", [0, -10.0, 1e9, float("nan"), "ten"])
def test_the_grid_rate_is_bounded(database, hz):
    """``hz`` sizes the time grid (1e9 Hz would be 2e10 steps for a 20 s scene)."""
    with pytest.raises(RacbfError, match=r"hz: must be a rate in \(0, 1000\] Hz") as err:
        load_scenes("nuscenes", str(database), hz=hz)
    assert "\n" not in str(err.value)
