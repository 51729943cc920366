"""Argoverse 2 source: synthetic files with known truth, the real shared samples, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from shapely.geometry import Point, Polygon, box
from shapely.ops import unary_union

from racbf.data import load_scenes
from racbf.data.sources.av2 import EGO_EXTENT, EGO_REAR_AXLE_TO_CENTER_M
from racbf.errors import RacbfError
from tests.data.av2_files import EGO_V, EGO_W, city_truth, write_scenario, write_sensor_log

pytest.importorskip("av2")


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    root = tmp_path_factory.mktemp("av2")
    write_sensor_log(root / "log-a")
    write_scenario(root / "scen")
    return root


@pytest.fixture(scope="module")
def scenes(synthetic):
    return {s.scene_id: s for s in load_scenes("av2", str(synthetic))}


def track(scene, name):
    k = scene.agent_ids.index(name)
    return scene.states[k], scene.inputs[k], scene.valid[k]


def test_cuboids_are_composed_into_the_city_frame(scenes):
    log = scenes["log-a"]
    assert log.dt == pytest.approx(0.1) and log.num_steps == 60
    assert "uuid-bollard" not in log.agent_ids  # static objects are skipped
    states, _, _ = track(log, "uuid-parked")
    assert np.allclose(states[:, :2], [30.0, 12.0], atol=1e-6)
    assert np.allclose(states[:, 3], 0.5, atol=1e-6) and np.allclose(states[:, 2], 0.0, atol=1e-3)
    states, _, _ = track(log, "uuid-mover")
    truth = np.array([city_truth("mover", t)[:2] for t in log.timestamps])
    assert np.abs(states[:, :2] - truth).max() < 0.01
    assert np.allclose(states[:, 2], 4.0, atol=0.01)
    k = log.agent_ids.index("uuid-mover")
    assert tuple(log.extents[k]) == (4.4, 1.8) and log.agent_types[k] == "vehicle"


def test_recording_car_is_agent_ego(scenes):
    log = scenes["log-a"]
    states, inputs, valid = track(log, "ego")
    assert valid.all() and log.agent_types[log.agent_ids.index("ego")] == "vehicle"
    yaw = EGO_W * log.timestamps
    rear = np.stack([EGO_V / EGO_W * np.sin(yaw), EGO_V / EGO_W * (1 - np.cos(yaw))], -1)
    centre = rear + EGO_REAR_AXLE_TO_CENTER_M * np.stack([np.cos(yaw), np.sin(yaw)], -1)
    assert np.abs(states[:, :2] - centre).max() < 0.01
    assert np.allclose(
        states[:, 2], math.hypot(EGO_V, EGO_W * EGO_REAR_AXLE_TO_CENTER_M), atol=0.01
    )
    assert np.allclose(inputs[:, 1], EGO_W, atol=0.005)
    assert tuple(log.extents[log.agent_ids.index("ego")]) == EGO_EXTENT


def test_map_and_static_option(synthetic, scenes):
    m = scenes["log-a"].map
    assert len(m.drivable_areas) == 1 and len(m.crossings) == 1 and len(m.lanes) == 1
    assert np.allclose(m.lanes[0].centerline[:, 1], 20.0) and m.lanes[0].left_boundary is not None
    (log,) = load_scenes("av2", str(synthetic / "log-a"), include_static=True)
    assert log.agent_types[log.agent_ids.index("uuid-bollard")] == "other"


def test_scenario_defaults(synthetic, scenes):
    scen = scenes["scen-1"]
    assert set(scen.agent_ids) == {"ego", "101", "102"}  # AV renamed, static dropped
    assert scen.dt == pytest.approx(0.1) and scen.num_steps == 110
    k = scen.agent_ids.index("101")
    assert tuple(scen.extents[k]) == (4.5, 2.0)
    assert np.allclose(scen.states[k, :, 2], 5.0, atol=1e-6)
    assert tuple(scen.extents[scen.agent_ids.index("102")]) == (0.7, 0.7)
    file = next((synthetic / "scen").glob("*.parquet"))
    assert [s.scene_id for s in load_scenes("av2", str(file))] == ["scen-1"]


def test_real_sensor_log(shared_data):
    log_dir = shared_data / "av2" / "sensor"
    (log,) = load_scenes("av2", str(log_dir))
    assert log.num_steps == 156 and log.dt == pytest.approx(0.1)
    assert "ego" in log.agent_ids and log.agent_types.count("vehicle") == 55  # 54 + ego
    vehicles = np.array(log.agent_types) == "vehicle"
    # composed correctly, moving vehicles are on the road (parked ones may be on lots or drives)
    road = unary_union([Polygon(p).buffer(0) for p in log.map.drivable_areas]).buffer(1.0)
    inner = box(*road.bounds).buffer(-20.0)
    moving = log.valid & (np.abs(log.states[..., 2]) > 2.0) & vehicles[:, None]
    points = [Point(p) for p in log.states[moving][::5, :2] if inner.contains(Point(p))]
    assert len(points) > 100
    assert np.mean([road.contains(p) for p in points]) > 0.98
    # parked cars (little net motion) come out still despite annotation jitter
    for k in np.nonzero(vehicles)[0]:
        pos = log.states[k, log.valid[k], :2]
        if log.valid[k].sum() > 30 and np.ptp(pos, axis=0).max() < 0.5:
            assert np.abs(log.states[k, log.valid[k], 2]).max() < 0.5


def test_real_scenario(shared_data):
    (scen,) = load_scenes("av2", str(shared_data / "av2" / "motion_forecasting"))
    assert scen.num_steps == 110 and "ego" in scen.agent_ids and scen.map is not None
    k = scen.agent_ids.index("ego")
    assert scen.valid[k].all() and np.abs(scen.states[k, :, 2]).max() < 40.0


def rewrite(log_dir, name, edit):
    file = log_dir / name
    table = pd.read_feather(file)
    out = edit(table)
    if isinstance(out, bytes):
        file.write_bytes(out)
    else:
        (out if out is not None else table).to_feather(file)
    return file


@pytest.mark.parametrize(
    ("name", "edit", "message"),
    [
        ("annotations.feather", lambda t: t.drop(columns=["tx_m"]), r"missing column\(s\) tx_m"),
        ("annotations.feather", lambda t: t.assign(extra=1), r"unexpected column\(s\) extra"),
        (
            "annotations.feather",
            lambda t: t.assign(tx_m=t.tx_m.astype(str)),
            r"column 'tx_m': expected numbers",
        ),
        (
            "annotations.feather",
            lambda t: t.__setitem__("ty_m", t.ty_m.where(t.index != 6, np.nan)),
            r"row 7, column 'ty_m': not finite",
        ),
        (
            "annotations.feather",
            lambda t: t.__setitem__("tz_m", t.tz_m.where(t.index != 2, np.inf)),
            r"row 3, column 'tz_m': not finite",
        ),
        (
            "annotations.feather",
            lambda t: t.__setitem__("width_m", t.width_m.where(t.index != 4, -1.0)),
            r"row 5, column 'width_m': must be positive",
        ),
        (
            "annotations.feather",
            lambda t: pd.concat([t, t.iloc[[0]]], ignore_index=True).sort_values(
                "timestamp_ns", kind="stable", ignore_index=True
            ),
            "duplicate frame",
        ),
        (
            "annotations.feather",
            lambda t: t.iloc[::-1].reset_index(drop=True),
            "time goes backwards",
        ),
        ("annotations.feather", lambda t: b"", "empty file"),
        ("annotations.feather", lambda t: b"\x89garbage\x00\x01" * 50, "not a valid feather file"),
        ("annotations.feather", lambda t: t.iloc[:0], "no rows"),
        (
            "city_SE3_egovehicle.feather",
            lambda t: t.iloc[[0, 2, 1, *range(3, len(t))]],
            "row 3, column 'timestamp_ns': time goes backwards",
        ),
        ("city_SE3_egovehicle.feather", lambda t: t.iloc[:3], "no ego pose within"),
    ],
)
def test_bad_sensor_files(tmp_path, name, edit, message):
    log_dir = write_sensor_log(tmp_path / "log-bad")
    file = rewrite(log_dir, name, edit)
    with pytest.raises(RacbfError, match=message) as err:
        load_scenes("av2", str(log_dir))
    assert str(file) in str(err.value) and "\n" not in str(err.value)


def test_bad_map_and_missing_pose_file(tmp_path):
    log_dir = write_sensor_log(tmp_path / "log-map")
    (map_file,) = (log_dir / "map").glob("*.json")
    map_file.write_text("{not json")
    with pytest.raises(RacbfError, match="not valid JSON"):
        load_scenes("av2", str(log_dir))
    map_file.write_text(json.dumps({"drivable_areas": {}}))
    with pytest.raises(RacbfError, match="not an AV2 vector map"):
        load_scenes("av2", str(log_dir))
    (log_dir / "city_SE3_egovehicle.feather").unlink()
    with pytest.raises(RacbfError, match="city_SE3_egovehicle.feather: missing file"):
        load_scenes("av2", str(log_dir))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda t: t.assign(object_type=t.object_type.where(t.index != 3, "ufo")),
            r"row 4, column 'object_type': unknown type 'ufo'",
        ),
        (
            lambda t: t.assign(position_x=t.position_x.where(t.index != 9, np.nan)),
            r"row 10, column 'position_x': not finite",
        ),
        (lambda t: pd.concat([t, t.iloc[[5]]], ignore_index=True), "duplicate frame"),
        (lambda t: t.drop(columns=["heading"]), r"missing column\(s\) heading"),
    ],
)
def test_bad_scenario(tmp_path, edit, message):
    file = write_scenario(tmp_path / "scen")
    edit(pd.read_parquet(file)).to_parquet(file)
    with pytest.raises(RacbfError, match=message) as err:
        load_scenes("av2", str(file))
    assert str(file) in str(err.value)


def test_paths_without_av2_data(tmp_path):
    with pytest.raises(RacbfError, match="no AV2 sensor logs"):
        load_scenes("av2", str(tmp_path))
    with pytest.raises(RacbfError, match="no such file"):
        load_scenes("av2", str(tmp_path / "nope"))
