"""Bad ScenarioNet input: each case is one RacbfError line naming the file, never a traceback,
and a pickle that would run code is refused before anything in it runs.

Every case writes one pickle (:func:`tests.data.test_scenarionet.scene_dict`, edited) into
``tmp_path``.
"""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest

from racbf.data import load_scenes
from racbf.data.safe_pickle import load_pickle
from racbf.data.skipped import counting
from racbf.errors import RacbfError
from tests.data.test_scenarionet import scene_dict, write_pickle


def one_line_error(path: Path, match: str, file: Path | None = None) -> str:
    with pytest.raises(RacbfError, match=match) as err:
        load_scenes("scenarionet", str(path))
    message = str(err.value)
    assert str(file or path) in message and "\n" not in message
    return message


class RunsShell:
    """Unpickles by calling ``os.system(command)`` (what a hostile file would do)."""

    def __init__(self, command: str):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class RunsEval:
    """Unpickles by calling ``eval`` on source that writes a file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (eval, (f"open({str(self.marker)!r}, 'w').write('ran')",))


class Custom:
    """A class of this module: its own global, which is not numpy's nor a builtin."""


@pytest.mark.parametrize("protocol", [2, pickle.DEFAULT_PROTOCOL, pickle.HIGHEST_PROTOCOL])
def test_code_in_a_pickle_never_runs(tmp_path, protocol):
    marker = tmp_path / "marker"
    for payload, name in (
        (RunsShell(f"touch {marker}"), f"{os.system.__module__}.system"),
        (RunsEval(marker), "builtins.eval"),
    ):
        scene = scene_dict()
        scene["metadata"]["note"] = payload  # deep inside an otherwise good scene
        file = write_pickle(tmp_path / "evil.pkl", scene, protocol)
        message = one_line_error(file, "refused to load")
        assert f"the pickle asks for {name} (only numpy arrays" in message
        assert not marker.exists()
    file = write_pickle(tmp_path / "custom.pkl", {"tracks": {}, "x": Custom()}, protocol)
    assert f"{__name__}.Custom" in one_line_error(file, "refused to load")


def test_a_refused_global_in_a_folder_skips_that_file_naming_it(tmp_path):
    """The pickle asking for code is refused (never run) and skipped with its one line; the
    folder's good scene is still read."""
    good = write_pickle(tmp_path / "a" / "good.pkl", scene_dict())
    evil = write_pickle(tmp_path / "b" / "evil.pkl", RunsShell("touch " + str(tmp_path / "ran")))
    with counting() as skipped:
        scenes = load_scenes("scenarionet", str(tmp_path))
    (alone,) = load_scenes("scenarionet", str(good))
    assert [s.scene_id for s in scenes] == [alone.scene_id]
    (message,) = skipped.messages
    assert str(evil) in message and re.search("posix.system|nt.system", message)
    assert "\n" not in message and not (tmp_path / "ran").exists()


def test_truncated_and_empty_pickles(tmp_path):
    data = pickle.dumps(scene_dict(), protocol=4)
    for cut in (len(data) // 2, len(data) - 1, 3):
        file = tmp_path / f"cut{cut}.pkl"
        file.write_bytes(data[:cut])
        one_line_error(file, "not a valid pickle")
    garbage = tmp_path / "garbage.pkl"
    garbage.write_bytes(b"\x80\x04this is not a pickle at all")
    one_line_error(garbage, "not a valid pickle")
    empty = tmp_path / "empty.pkl"
    empty.write_bytes(b"")
    one_line_error(empty, "empty file")


def test_non_scene_payloads(tmp_path):
    one_line_error(write_pickle(tmp_path / "list.pkl", [1, 2, 3]), "not a ScenarioNet scene.*list")
    one_line_error(write_pickle(tmp_path / "array.pkl", np.zeros(3)), "found ndarray")
    one_line_error(write_pickle(tmp_path / "dict.pkl", {"id": "x"}), "without 'tracks'")


def test_nan_positions(tmp_path):
    scene = scene_dict()
    scene["tracks"]["car"]["state"]["position"][30, 0] = np.nan
    message = one_line_error(write_pickle(tmp_path / "nan.pkl", scene), "not finite")
    assert "row 30" in message and "track car position" in message
    scene = scene_dict()  # padding (invalid steps) may hold anything
    scene["tracks"]["car"]["state"]["position"][3] = np.nan
    (loaded,) = load_scenes("scenarionet", str(write_pickle(tmp_path / "pad.pkl", scene)))
    assert np.isfinite(loaded.states).all()


def test_nan_heading_and_velocity(tmp_path):
    for name in ("heading", "velocity"):
        scene = scene_dict()
        scene["tracks"]["ego"]["state"][name][12] = np.inf
        one_line_error(write_pickle(tmp_path / f"{name}.pkl", scene), f"track ego {name}")


def test_headings_in_degrees(tmp_path):
    scene = scene_dict()
    for track in scene["tracks"].values():
        track["state"]["heading"] = np.degrees(track["state"]["heading"])
    one_line_error(write_pickle(tmp_path / "deg.pkl", scene), "headings disagree")


def test_no_vehicles(tmp_path):
    scene = scene_dict()
    for tid in ("car", "ego"):
        scene["tracks"][tid]["type"] = "TRAFFIC_BARRIER"
    one_line_error(write_pickle(tmp_path / "none.pkl", scene), "no vehicles")
    scene = scene_dict()  # vehicles that are never valid are no vehicles either
    scene["tracks"] = {"ped": scene["tracks"]["ped"], "ego": scene["tracks"]["ego"]}
    scene["tracks"]["ego"]["state"]["valid"][:] = False
    one_line_error(write_pickle(tmp_path / "invalid.pkl", scene), "no vehicles")


def test_bad_fields(tmp_path):
    cases = []
    scene = scene_dict()
    scene["tracks"]["car"]["state"]["velocity"] = np.zeros((59, 2))
    cases.append((scene, r"track car: state 'velocity' has shape \(59, 2\), expected \(60, 2\)"))
    scene = scene_dict()
    del scene["tracks"]["ped"]["state"]["width"]
    cases.append((scene, "neither 'length'/'width' nor 'size'"))
    scene = scene_dict()
    scene["tracks"]["ped"]["state"]["heading"] = ["north"] * 60
    cases.append((scene, "state 'heading' is not numeric"))
    scene = scene_dict()
    scene["tracks"]["car"]["state"]["length"][20:] = 0.0
    cases.append((scene, "track car: length and width must be positive"))
    scene = scene_dict()
    scene["metadata"]["sdc_id"] = "nobody"
    cases.append((scene, "the ego 'nobody' .* is not one of the tracks"))
    scene = scene_dict()
    scene["tracks"]["ego"]["type"] = "TRAFFIC_CONE"
    cases.append((scene, "the ego track 'ego' is a static object"))
    scene = scene_dict()
    del scene["metadata"]["ts"]
    cases.append((scene, "no time stamps"))
    scene = scene_dict()
    scene["metadata"]["ts"] = scene["metadata"]["ts"][::-1]
    cases.append((scene, "not increasing"))
    scene = scene_dict()
    scene["map_features"]["lane-1"]["polyline"] = np.zeros(5)
    cases.append((scene, "map feature lane-1: 'polyline' has shape"))
    scene = scene_dict()
    scene["tracks"]["car"]["type"] = None
    cases.append((scene, "track car: 'type' is not a string"))
    for k, (scene, match) in enumerate(cases):
        one_line_error(write_pickle(tmp_path / f"case{k}.pkl", scene), match)


def test_paths(tmp_path):
    with pytest.raises(RacbfError, match="needs --path"):
        load_scenes("scenarionet", None)
    one_line_error(tmp_path / "missing", "no such file or directory")
    (tmp_path / "empty").mkdir()
    one_line_error(tmp_path / "empty", "no ScenarioNet scene pickles")
    with pytest.raises(RacbfError, match="unexpected keyword argument 'colour'"):
        load_scenes("scenarionet", str(tmp_path), colour="red")


def test_safe_pickle_allows_numpy_and_containers(tmp_path):
    """What ScenarioNet files hold still loads, in every pickle protocol."""
    value = {
        "a": np.arange(6, dtype=np.float32).reshape(2, 3),
        "b": np.array([True, False]),
        "c": [1, 2.5, "x", None, (3, 4), {5, 6}, frozenset({7})],
        "d": np.float64(1.5),
        "e": np.int64(3),
    }
    for protocol in range(pickle.HIGHEST_PROTOCOL + 1):
        file = write_pickle(tmp_path / f"p{protocol}.pkl", value, protocol)
        loaded = load_pickle(file)
        assert np.array_equal(loaded["a"], value["a"]) and loaded["a"].dtype == np.float32
        assert loaded["c"] == value["c"] and loaded["d"] == 1.5 and loaded["e"] == 3


@pytest.mark.parametrize(
    ("summary", "mapping", "message"),
    [
        ({"../../etc/x.pkl": {}}, None, "key '../../etc/x.pkl' is not a scene file name"),
        ({"/etc/x.pkl": {}}, None, "key '/etc/x.pkl' is not a scene file name"),
        ({"inner/x.pkl": {}}, None, "key 'inner/x.pkl' is not a scene file name"),
        ({"x.txt": {}}, None, "key 'x.txt' is not a scene file name"),
        ({"x.pkl": {}}, {"x.pkl": "/etc"}, "maps to the absolute folder '/etc'"),
    ],
)
def test_an_index_entry_that_is_not_a_scene_name_is_refused(tmp_path, summary, mapping, message):
    """A summary key is a bare scene file name; a mapping folder is relative."""
    dataset = tmp_path / "dataset"
    (dataset / "inner").mkdir(parents=True)
    write_pickle(dataset / "inner" / "x.pkl", scene_dict())
    write_pickle(dataset / "dataset_summary.pkl", summary)
    index = dataset / "dataset_summary.pkl"
    if mapping is not None:
        write_pickle(dataset / "dataset_mapping.pkl", mapping)
        index = dataset / "dataset_mapping.pkl"
    one_line_error(dataset, re.escape(message), index)


def test_a_combined_dataset_reads_the_parts_it_points_at(tmp_path):
    """ScenarioNet's combine_dataset maps each scene to its part's folder, relative to the
    combined folder (``../part_0``): those scenes are read."""
    write_pickle(tmp_path / "part_0" / "x.pkl", scene_dict())
    combined = tmp_path / "combined"
    write_pickle(combined / "dataset_summary.pkl", {"x.pkl": {}})
    write_pickle(combined / "dataset_mapping.pkl", {"x.pkl": "../part_0"})
    (scene,) = load_scenes("scenarionet", str(combined))
    (alone,) = load_scenes("scenarionet", str(tmp_path / "part_0" / "x.pkl"))
    assert scene.scene_id == alone.scene_id and (scene.states == alone.states).all()
