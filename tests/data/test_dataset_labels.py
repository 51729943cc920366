"""Dataset and recording labels of prepared scenes (:mod:`racbf.data.prepared`): nuScenes and
Waymo are separate datasets of the one ``scenarionet`` source, CommonRoad benchmark IDs of one
map are one recording, and ``racbf train``'s loader hands both to training.

Expected labels come from the raw files: the pickle's ``metadata["dataset"]`` as stored, the
XML root's ``benchmarkID`` attribute read here from the file's bytes.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from racbf.cli.learn import load_datasets
from racbf.data.fitting import FitConfig
from racbf.data.safe_pickle import load_pickle
from racbf.data.sources.scenarionet import DESCRIPTION_GLOBALS
from racbf.pipelines.prepare import run_prepare
from tests.data.test_parallel_prepare import linked, shared

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
PAIRS = {"theta_max_deg": 100.0, "radius": 30.0, "vehicles_only": True}
NUSCENES = "scenarionet/nuscenes/sd_nuscenes_scene-0061.pkl"
WAYMO = "scenarionet/waymo/sd_waymo_250011f460de6135.pkl"  # current format: has metadata
OLD_WAYMO = "scenarionet/waymo/sd_waymo_8d3d061e518531d0.pkl"  # "old format": no metadata
# two windows of one US-101 recording (map 8), one of another map, one highD scenario
CR = (
    "USA_US101/USA_US101-8_2_T-1.xml",
    "USA_US101/USA_US101-8_3_T-1.xml",
    "USA_US101/USA_US101-22_2_T-1.xml",
    "DEU_LocationALower/DEU_LocationALower-11_10_T-1.xml",
)


def prepare(source: str, folder: Path, out: Path) -> dict:
    options = {"window_s": 0}  # whole recordings: one scene per file
    run_prepare(source, str(folder), out, options, FitConfig(), PAIRS, False, progress=False)
    return json.loads((out / "summary.json").read_text())


def stored_dataset(pickle: Path) -> str | None:
    """``metadata["dataset"]`` of a ScenarioNet pickle, as stored (restricted unpickler)."""
    raw = load_pickle(pickle, DESCRIPTION_GLOBALS)
    return (raw.get("metadata") or {}).get("dataset")


def test_nuscenes_and_waymo_are_separate_datasets(tmp_path):
    pickles = [shared(NUSCENES), shared(WAYMO), shared(OLD_WAYMO)]
    assert stored_dataset(pickles[0]) == "nuscenes" and stored_dataset(pickles[1]) == "waymo"
    assert stored_dataset(pickles[2]) is None  # named by its file name only
    summary = prepare("scenarionet", linked(tmp_path / "in", pickles), tmp_path / "d")
    by_id = {f["scene_id"]: f for f in summary["files"]}
    assert set(by_id) >= {"scene-0061"}
    datasets = sorted(f["dataset"] for f in summary["files"])
    assert datasets == ["scenarionet/nuscenes", "scenarionet/waymo", "scenarionet/waymo"]
    assert by_id["scene-0061"]["dataset"] == "scenarionet/nuscenes"
    assert summary["source"] == "scenarionet"
    per = summary["per_source"]
    assert set(per) == {"scenarionet/nuscenes", "scenarionet/waymo"}
    assert per["scenarionet/nuscenes"]["scenes"] == 1 and per["scenarionet/waymo"]["scenes"] == 2
    assert sum(p["pairs"] for p in per.values()) == summary["pairs"]
    assert sum(p["seconds"] for p in per.values()) == pytest.approx(summary["seconds"])
    scenes, rows, sources, recordings = load_datasets([tmp_path / "d"])
    assert len(scenes) == len(rows) == 3
    assert sources == [f["dataset"] for f in summary["files"]]
    assert [s.dataset for s in scenes] == sources  # stored in the scene files too
    assert (
        recordings
        == [f["recording"] for f in summary["files"]]
        == [f["scene_id"] for f in summary["files"]]
    )


def benchmark(file: Path) -> str:
    return re.search(rb'benchmarkID="([^"]+)"', file.read_bytes()[:2000]).group(1).decode()


def test_commonroad_ids_of_one_map_are_one_recording(tmp_path):
    files = [shared("commonroad") / f for f in CR]
    ids = [benchmark(f) for f in files]
    summary = prepare("commonroad", linked(tmp_path / "in", files), tmp_path / "d")
    by_id = {f["scene_id"]: f for f in summary["files"]}
    assert set(by_id) == set(ids)
    assert by_id["USA_US101-8_2_T-1"]["recording"] == by_id["USA_US101-8_3_T-1"]["recording"]
    assert len({f["recording"] for f in summary["files"]}) == 3
    assert by_id["USA_US101-22_2_T-1"]["dataset"] == "commonroad/NGSIM"
    assert by_id["DEU_LocationALower-11_10_T-1"]["dataset"] == "commonroad/highD"
    assert set(summary["per_source"]) == {"commonroad/NGSIM", "commonroad/highD"}
    assert summary["per_source"]["commonroad/NGSIM"]["scenes"] == 3
    _, _, sources, recordings = load_datasets([tmp_path / "d"])
    assert len(set(recordings)) == 3 and len(set(sources)) == 2


def test_folders_without_labels_still_load(tmp_path):
    """A folder prepared before the labels: its scenes take the summary's source."""
    files = [shared("commonroad") / CR[0], shared("commonroad") / CR[1]]
    prepare("commonroad", linked(tmp_path / "in", files), tmp_path / "d")
    summary_file = tmp_path / "d" / "summary.json"
    summary = json.loads(summary_file.read_text())
    for f in summary["files"]:
        del f["dataset"], f["recording"]
    summary["per_source"] = {"commonroad": summary["per_source"]["commonroad/NGSIM"]}
    summary_file.write_text(json.dumps(summary))
    scenes, rows, sources, _ = load_datasets([tmp_path / "d"])
    assert sources == ["commonroad", "commonroad"] and len(scenes) == len(rows) == 2
    _, _, _, recordings = load_datasets([tmp_path / "d"])
    assert recordings == [f["scene_id"] for f in summary["files"]]
