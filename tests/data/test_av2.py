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
from racbf.data.sources.av2 import EGO_EXTENT, EGO_REAR_AXLE_TO_CENTER_M, yaw_of
from racbf.errors import RacbfError
from tests.data.av2_files import (
    EGO_V,
    EGO_W,
    MINING_EGO_BOX,
    MINING_EGO_UUID,
    city_truth,
    write_mining_log,
    write_scenario,
    write_sensor_log,
)

MINING_LOG = "3b3570b4-7b0b-3268-a571-b0889dbf40b6"
MINING_STATIC = ("BOLLARD", "CONSTRUCTION_CONE")
# degree 4 over 5-sample windows interpolates: fitted x, y, θ equal the raw samples
INTERPOLATING_FIT = {"degree": 4, "window_s": 0.01, "fold_yaw_flips": False}

pytest.importorskip("av2")


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    root = tmp_path_factory.mktemp("av2")
    write_sensor_log(root / "log-a")
    write_scenario(root / "scen")
    write_mining_log(root / "mine")
    return root


@pytest.fixture(scope="module")
def scenes(synthetic):
    return {s.scene_id: s for s in load_scenes("av2", str(synthetic), window_s=0)}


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


def ego_centre(t: np.ndarray) -> np.ndarray:
    """Box centre ``[T, 2]`` of the synthetic ego: rear axle on the arc, 1.4 m ahead."""
    yaw = EGO_W * t
    rear = np.stack([EGO_V / EGO_W * np.sin(yaw), EGO_V / EGO_W * (1 - np.cos(yaw))], -1)
    return rear + EGO_REAR_AXLE_TO_CENTER_M * np.stack([np.cos(yaw), np.sin(yaw)], -1)


def test_recording_car_is_agent_ego(scenes):
    log = scenes["log-a"]
    assert log.ego_id == "ego" and log.agent_ids.count("ego") == 1
    states, inputs, valid = track(log, "ego")
    assert valid.all() and log.agent_types[log.agent_ids.index("ego")] == "vehicle"
    assert np.abs(states[:, :2] - ego_centre(log.timestamps)).max() < 0.01
    assert np.allclose(
        states[:, 2], math.hypot(EGO_V, EGO_W * EGO_REAR_AXLE_TO_CENTER_M), atol=0.01
    )
    assert np.allclose(inputs[:, 1], EGO_W, atol=0.005)
    assert tuple(log.extents[log.agent_ids.index("ego")]) == EGO_EXTENT


def test_map_and_static_option(synthetic, scenes):
    m = scenes["log-a"].map
    assert len(m.drivable_areas) == 1 and len(m.crossings) == 1 and len(m.lanes) == 1
    assert np.allclose(m.lanes[0].centerline[:, 1], 20.0) and m.lanes[0].left_boundary is not None
    (log,) = load_scenes("av2", str(synthetic / "log-a"), include_static=True, window_s=0)
    assert log.agent_types[log.agent_ids.index("uuid-bollard")] == "other"


def test_mining_layout_shuffled_rows_and_ego_once(scenes):
    mine = scenes["mine"]  # scene id: the log folder's name
    assert mine.ego_id == "ego" and mine.agent_ids.count("ego") == 1
    assert MINING_EGO_UUID not in mine.agent_ids  # the EGO_VEHICLE track is the ego, once
    assert set(mine.agent_ids) == {"ego", "uuid-parked", "uuid-mover", "uuid-ped"}
    assert mine.dt == pytest.approx(0.1) and mine.num_steps == 60
    states, _, valid = track(mine, "uuid-mover")
    truth = np.array([city_truth("mover", t)[:2] for t in mine.timestamps])
    assert valid.all() and np.abs(states[:, :2] - truth).max() < 0.01
    states, _, valid = track(mine, "uuid-ped")
    assert np.allclose(states[:, 3], math.pi / 2, atol=1e-6)
    states, _, valid = track(mine, "ego")
    assert valid.all() and np.abs(states[:, :2] - ego_centre(mine.timestamps)).max() < 0.01
    assert tuple(mine.extents[mine.agent_ids.index("ego")]) == MINING_EGO_BOX[:2]


def test_scenario_defaults(synthetic, scenes):
    scen = scenes["scen-1"]
    assert scen.ego_id == "ego"
    assert set(scen.agent_ids) == {"ego", "101", "102"}  # AV renamed, static dropped
    assert scen.dt == pytest.approx(0.1) and scen.num_steps == 110
    k = scen.agent_ids.index("101")
    assert tuple(scen.extents[k]) == (4.5, 2.0)
    assert np.allclose(scen.states[k, :, 2], 5.0, atol=1e-6)
    assert tuple(scen.extents[scen.agent_ids.index("102")]) == (0.7, 0.7)
    file = next((synthetic / "scen").glob("*.parquet"))
    assert [s.scene_id for s in load_scenes("av2", str(file), window_s=0)] == ["scen-1"]


def test_real_sensor_log(shared_data):
    log_dir = shared_data / "av2" / "sensor"
    (log,) = load_scenes("av2", str(log_dir), window_s=0)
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
    (file,) = (shared_data / "av2" / "motion_forecasting").rglob("scenario_*.parquet")
    (scen,) = load_scenes("av2", str(file.parent), fit=INTERPOLATING_FIT, window_s=0)
    raw = pd.read_parquet(file)
    assert scen.scene_id == raw["scenario_id"].iloc[0] == file.parent.name
    moving = raw[
        raw["object_type"].isin(["vehicle", "bus", "pedestrian", "cyclist", "motorcyclist"])
    ]
    ids = {"ego" if t == "AV" else t for t in moving["track_id"]}
    assert set(scen.agent_ids) == ids and scen.ego_id == "ego" and scen.map is not None
    assert scen.num_steps == 110
    k = scen.agent_ids.index("ego")
    assert scen.valid[k].all() and np.abs(scen.states[k, :, 2]).max() < 40.0
    other = moving[moving["track_id"] != "AV"]
    agent = [scen.agent_ids.index(t) for t in other["track_id"]]
    step = other["timestep"].to_numpy()
    assert (
        np.abs(scen.states[agent, step, :2] - other[["position_x", "position_y"]].to_numpy()).max()
        < 1e-6
    )
    turn = np.angle(np.exp(1j * (scen.states[agent, step, 3] - other["heading"].to_numpy())))
    assert np.abs(turn).max() < 1e-6


def test_real_scenario_headings_in_degrees(shared_data, tmp_path):
    (file,) = (shared_data / "av2" / "motion_forecasting").rglob("scenario_*.parquet")
    table = pd.read_parquet(file)
    table["heading"] = np.degrees(table["heading"])
    copy = tmp_path / file.name
    table.to_parquet(copy)
    with pytest.raises(RacbfError, match="headings disagree with the direction of motion") as err:
        load_scenes("av2", str(copy), window_s=0)
    assert str(copy) in str(err.value) and "\n" not in str(err.value)


@pytest.fixture(scope="module")
def mining(shared_data):
    """(scene with the interpolating fit, raw annotations, raw poses) of the Miami log."""
    log_dir = shared_data / "av2" / "scenario_mining" / MINING_LOG
    (scene,) = load_scenes("av2", str(log_dir), fit=INTERPOLATING_FIT, window_s=0)
    raw = pd.read_feather(log_dir / "annotations_with_ego.feather")
    return scene, raw, pd.read_feather(log_dir / "city_SE3_egovehicle.feather")


def wrapped(values: np.ndarray) -> np.ndarray:
    """``values [N, 3]`` (x, y, yaw differences) with the yaw column wrapped to (-π, π]."""
    return np.column_stack([values[:, :2], np.angle(np.exp(1j * values[:, 2]))])


def on_grid(
    t: np.ndarray, step: np.ndarray, dt: float, xy: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One track's samples (x, y ``[N, 2]``, yaw ``[N]`` at sorted times ``t [N]``, s) at their
    grid times ``step·dt`` by ``np.interp`` (yaw unwrapped): ``([N, 3], inner [N])``, inner
    where both neighbouring steps are samples of the track (ends extrapolate instead)."""
    grid = step * dt
    line = [np.interp(grid, t, v) for v in (xy[:, 0], xy[:, 1], np.unwrap(yaw))]
    inner = np.zeros(len(t), dtype=bool)
    inner[1:-1] = (np.diff(step)[:-1] == 1) & (np.diff(step)[1:] == 1)
    return np.column_stack(line), inner


def city_frame(raw: pd.DataFrame, poses: pd.DataFrame):
    """Each cuboid composed with the nearest ego pose: (city centre ``[R, 3]``, yaw ``[R]``,
    ego rear-axle position ``[R, 2]`` and forward axis ``[R, 2]``), with scipy."""
    from scipy.spatial.transform import Rotation

    pose_ns = poses["timestamp_ns"].to_numpy()
    near = np.abs(pose_ns[None, :] - raw["timestamp_ns"].to_numpy()[:, None]).argmin(axis=1)
    ego = Rotation.from_quat(poses[["qx", "qy", "qz", "qw"]].to_numpy()[near])
    box = Rotation.from_quat(raw[["qx", "qy", "qz", "qw"]].to_numpy())
    ego_t = poses[["tx_m", "ty_m", "tz_m"]].to_numpy()[near]
    centre = ego.apply(np.array(raw[["tx_m", "ty_m", "tz_m"]], dtype=float)) + ego_t
    rot = (ego * box).as_matrix()
    return centre, np.arctan2(rot[:, 1, 0], rot[:, 0, 0]), ego_t[:, :2], ego.as_matrix()[:, :2, 0]


def test_real_scenario_mining_states_match_raw_cuboids(mining):
    scene, raw, poses = mining
    stamps = raw["timestamp_ns"].to_numpy()
    assert (np.diff(stamps) < 0).any()  # the file's rows are not in time order
    assert scene.scene_id == MINING_LOG and scene.dt == pytest.approx(0.1)
    assert scene.num_steps == len(np.unique(stamps)) == 157
    step = np.round((stamps - stamps.min()) / 1e8).astype(int)
    centre, yaw, _, _ = city_frame(raw, poses)
    objects = (~raw["category"].isin([*MINING_STATIC, "EGO_VEHICLE"])).to_numpy()
    agent = np.array([scene.agent_ids.index(u) for u in raw["track_uuid"][objects]])
    got = scene.states[agent, step[objects]]
    t = (stamps - stamps.min()) / 1e9
    for a in np.unique(agent):  # each sample moved from its sweep to its grid time
        rows = np.flatnonzero(objects)[agent == a]
        rows = rows[np.argsort(t[rows])]
        expected, inner = on_grid(t[rows], step[rows], scene.dt, centre[rows, :2], yaw[rows])
        mine = scene.states[a, step[rows]][:, [0, 1, 3]]
        assert np.abs(wrapped(mine - expected)[inner]).max(initial=0.0) < 1e-6
    assert np.abs(got[:, :2] - centre[objects, :2]).max() < 0.05  # sweeps are ms off the grid
    valid = np.zeros_like(scene.valid)
    valid[agent, step[objects]] = True
    ego = scene.agent_ids.index("ego")
    valid[ego] = scene.valid[ego]
    assert (valid == scene.valid).all()
    for uuid, rows in raw[objects].groupby("track_uuid"):
        k = scene.agent_ids.index(uuid)
        assert tuple(scene.extents[k]) == (rows["length_m"].median(), rows["width_m"].median())


def test_real_scenario_mining_ego_is_present_once(mining):
    scene, raw, poses = mining
    is_ego = (raw["category"] == "EGO_VEHICLE").to_numpy()
    (uuid,) = raw["track_uuid"][is_ego].unique()
    assert scene.ego_id == "ego" and scene.agent_ids.count("ego") == 1
    assert uuid not in scene.agent_ids
    assert len(scene.agent_ids) == raw["track_uuid"][~raw["category"].isin(MINING_STATIC)].nunique()
    stamps = raw["timestamp_ns"].to_numpy()
    step = np.round((stamps[is_ego] - stamps.min()) / 1e8).astype(int)
    _, _, rear, forward = city_frame(raw[is_ego], poses)
    k = scene.agent_ids.index("ego")
    assert scene.valid[k].sum() == is_ego.sum() == 157
    expected = rear + EGO_REAR_AXLE_TO_CENTER_M * forward
    t = (stamps[is_ego] - stamps.min()) / 1e9
    heading = np.arctan2(forward[:, 1], forward[:, 0])
    line, inner = on_grid(t, step, scene.dt, expected, heading)
    assert np.abs(scene.states[k, step, :2] - line[:, :2])[inner].max() < 1e-6
    assert np.abs(scene.states[k, step, :2] - expected).max() < 0.05  # sweeps are ms off the grid
    assert tuple(scene.extents[k]) == (4.877, 2.0)
    assert scene.agent_types[k] == "vehicle"
    assert scene.agent_types.count("vehicle") == 89  # 88 annotated vehicles + the ego


def test_real_scenario_mining_on_its_map(shared_data):
    """Default fit; moving vehicles lie on the log's drivable area (checks the city frame)."""
    (scene,) = load_scenes("av2", str(shared_data / "av2" / "scenario_mining"), window_s=0)
    assert scene.map is not None and len(scene.map.lanes) > 0
    road = unary_union([Polygon(p).buffer(0) for p in scene.map.drivable_areas]).buffer(1.0)
    vehicles = np.array(scene.agent_types) == "vehicle"
    moving = scene.valid & (np.abs(scene.states[..., 2]) > 2.0) & vehicles[:, None]
    points = [Point(p) for p in scene.states[moving][::3, :2]]
    assert len(points) > 100
    assert np.mean([road.contains(p) for p in points]) > 0.95


def test_real_folder_of_all_layouts(shared_data):
    scenes = load_scenes("av2", str(shared_data / "av2"), window_s=0)
    assert sorted(s.scene_id for s in scenes) == sorted(
        [MINING_LOG, "adcf7d18-0510-35b0-a2fa-b4cea13a6d76", "0a1e6f0a-1817-4a98-b02e-db8c9327d151"]
    )
    for scene in scenes:
        assert (
            scene.agent_ids.count(scene.ego_id) == 1
            and len(set(scene.agent_ids)) == scene.num_agents
        )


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
        load_scenes("av2", str(log_dir), window_s=0)
    assert str(file) in str(err.value) and "\n" not in str(err.value)


def test_bad_map_and_missing_pose_file(tmp_path):
    log_dir = write_sensor_log(tmp_path / "log-map")
    (map_file,) = (log_dir / "map").glob("*.json")
    map_file.write_text("{not json")
    with pytest.raises(RacbfError, match="not valid JSON"):
        load_scenes("av2", str(log_dir), window_s=0)
    map_file.write_text(json.dumps({"drivable_areas": {}}))
    with pytest.raises(RacbfError, match="not an AV2 vector map"):
        load_scenes("av2", str(log_dir), window_s=0)
    (log_dir / "city_SE3_egovehicle.feather").unlink()
    with pytest.raises(RacbfError, match="city_SE3_egovehicle.feather: missing file"):
        load_scenes("av2", str(log_dir), window_s=0)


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
        load_scenes("av2", str(file), window_s=0)
    assert str(file) in str(err.value)


def test_paths_without_av2_data(tmp_path):
    with pytest.raises(RacbfError, match="no AV2 sensor logs"):
        load_scenes("av2", str(tmp_path), window_s=0)
    with pytest.raises(RacbfError, match="no such file"):
        load_scenes("av2", str(tmp_path / "nope"), window_s=0)


def test_yaw_of_is_the_same_bytes_wherever_the_arrays_lie_in_memory():
    """numpy's AVX-512 arctan2 on a strided view drops to libm (1 ulp apart) when its output
    is allocated right after the view's array, which made ``--workers 2`` differ from 1 on the
    shared sensor log. Many copies at shifting heap places: one result, equal to atan2."""
    rng = np.random.default_rng(0)
    theta = rng.uniform(-np.pi, np.pi, 156)  # the shared sensor log's ego has 156 poses
    rot = np.zeros((len(theta), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 2, 2] = np.cos(theta), -np.sin(theta), 1.0
    rot[:, 1, 0], rot[:, 1, 1] = np.sin(theta), np.cos(theta)
    held, results = [], set()
    for _ in range(3000):  # the plain strided call gave 2 distinct results here, every seed
        held.append(np.empty(int(rng.integers(1, 3000)), np.uint8))  # shift the heap
        if len(held) > 50:
            held.pop(int(rng.integers(50)))
        results.add(yaw_of(rot.copy()).tobytes())
    assert len(results) == 1
    expected = [math.atan2(s, c) for s, c in zip(rot[:, 1, 0], rot[:, 0, 0], strict=True)]
    np.testing.assert_allclose(np.frombuffer(results.pop()), expected, rtol=0, atol=1e-15)
