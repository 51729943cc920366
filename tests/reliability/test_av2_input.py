"""Bad Argoverse 2 input: each case is one RacbfError line naming the file, never a traceback.

Every case edits one synthetic file (:mod:`tests.data.av2_files`) in ``tmp_path``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from racbf.data import load_scenes
from racbf.errors import RacbfError
from tests.data.av2_files import write_mining_log, write_scenario, write_sensor_log

pytest.importorskip("av2")

MINING = "annotations_with_ego.feather"
SENSOR = "annotations.feather"
POSES = "city_SE3_egovehicle.feather"
QUAT = ["qw", "qx", "qy", "qz"]


def edit(file: Path, change: Callable[[pd.DataFrame], pd.DataFrame | None]) -> Path:
    """Rewrite a feather/parquet ``file`` with ``change`` applied to its table."""
    parquet = file.suffix == ".parquet"
    table = pd.read_parquet(file) if parquet else pd.read_feather(file)
    out = change(table)
    out = table if out is None else out
    out.to_parquet(file) if parquet else out.to_feather(file)
    return file


def one_line_error(path: Path, file: Path, match: str) -> str:
    with pytest.raises(RacbfError, match=match) as err:
        load_scenes("av2", str(path), window_s=0)
    message = str(err.value)
    assert str(file) in message and "\n" not in message
    return message


def first_moving_row(table: pd.DataFrame) -> int:
    """Index of the first row of a moving object (not the ego, not static)."""
    return int(np.argmax(table["category"].isin(["REGULAR_VEHICLE", "PEDESTRIAN"]).to_numpy()))


@pytest.fixture(params=["sensor", "mining"])
def log(request, tmp_path) -> tuple[Path, Path]:
    """(log dir, annotation file) of a synthetic log in either layout."""
    if request.param == "sensor":
        return write_sensor_log(tmp_path / "log"), tmp_path / "log" / SENSOR
    return write_mining_log(tmp_path / "log"), tmp_path / "log" / MINING


@pytest.mark.parametrize("scale", [1e200, 1e-200])
def test_scaled_quaternions_are_the_same_rotation(log, scale):
    """Any finite nonzero quaternion is normalised, without over- or underflowing its norm."""
    log_dir, file = log
    (before,) = load_scenes("av2", str(log_dir), window_s=0)
    edit(file, lambda t: t.assign(**{q: t[q] * scale for q in QUAT}))
    edit(log_dir / POSES, lambda t: t.assign(**{q: t[q] * scale for q in QUAT}))
    (after,) = load_scenes("av2", str(log_dir), window_s=0)
    assert after.agent_ids == before.agent_ids
    assert np.allclose(after.states, before.states, atol=1e-9)


def test_overflowing_qw_reads_as_the_identity(log):
    """qw = 1e200 beside unit-size qx..qz: the box is aligned with the ego frame of its sweep."""
    log_dir, file = log
    table = pd.read_feather(file)
    k = first_moving_row(table)
    edit(file, lambda t: t.assign(qw=t["qw"].where(t.index != k, 1e200)))
    (scene,) = load_scenes("av2", str(log_dir), fit={"degree": 4, "window_s": 0.01}, window_s=0)
    assert np.isfinite(scene.states).all()
    poses = pd.read_feather(log_dir / POSES)
    near = int(np.abs(poses["timestamp_ns"] - table["timestamp_ns"].iloc[k]).argmin())
    w, x, y, z = poses[QUAT].iloc[near]
    ego_yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    step = np.round((table["timestamp_ns"].iloc[k] - table["timestamp_ns"].min()) / 1e8)
    agent = scene.agent_ids.index(table["track_uuid"].iloc[k])
    # the sample moves from its sweep to its grid time (< 1 ms): the heading changes < 0.01 rad
    assert np.angle(np.exp(1j * (scene.states[agent, int(step), 3] - ego_yaw))) == pytest.approx(
        0.0, abs=0.01
    )


def test_zero_quaternion_names_the_file_row(log):
    log_dir, file = log
    k = first_moving_row(pd.read_feather(file))
    edit(file, lambda t: t.assign(**{q: t[q].where(t.index != k, 0.0) for q in QUAT}))
    one_line_error(log_dir, file, rf"row {k + 1}, columns 'qw'..'qz': zero quaternion")


@pytest.mark.parametrize("bad", [np.inf, np.nan])
def test_non_finite_quaternion(log, bad):
    log_dir, file = log
    k = first_moving_row(pd.read_feather(file))
    edit(file, lambda t: t.assign(qz=t["qz"].where(t.index != k, bad)))
    one_line_error(log_dir, file, rf"row {k + 1}, column 'qz': not finite")


def test_zero_pose_quaternion_names_the_pose_row(log):
    log_dir, _ = log
    poses = log_dir / POSES
    edit(poses, lambda t: t.assign(**{q: t[q].where(t.index != 20, 0.0) for q in QUAT}))
    # poses are at 100 Hz and every 10th is a sweep: row 21 is the pose of sweep 2
    one_line_error(log_dir, poses, r"row 21, columns 'qw'..'qz': zero quaternion")


def test_only_static_objects(log):
    log_dir, file = log
    edit(file, lambda t: t[t["category"].isin(["BOLLARD", "EGO_VEHICLE"])])
    one_line_error(log_dir, file, r"no moving objects \(only static ones\) besides the ego")
    (scene,) = load_scenes("av2", str(log_dir), include_static=True, window_s=0)
    assert sorted(scene.agent_ids) == ["ego", "uuid-bollard"]


def test_static_option_reads_no_objects_at_all(log):
    log_dir, file = log
    edit(file, lambda t: t[t["category"] == "EGO_VEHICLE"] if MINING in file.name else t.iloc[:0])
    match = "no objects besides the ego" if MINING in file.name else "no rows"
    with pytest.raises(RacbfError, match=match):
        load_scenes("av2", str(log_dir), include_static=True, window_s=0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t: t.iloc[:0], "no rows"),
        (lambda t: t.drop(columns=["qw"]), r"missing column\(s\) qw"),
        (lambda t: t.assign(tx_m=t["tx_m"].astype(str)), "column 'tx_m': expected numbers"),
        # a 0.2 s hole around sweep 30 (t = 3.0 s): its nearest pose is 0.1 s away
        (lambda t: t.drop(index=range(291, 310)), r"no ego pose within 0.05 s of sweep"),
        (lambda t: t.iloc[[0, 2, 1, *range(3, len(t))]], "row 3, .*time goes backwards"),
    ],
)
def test_bad_pose_file(log, change, message):
    log_dir, _ = log
    poses = edit(log_dir / POSES, change)
    one_line_error(log_dir, poses, message)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t: t.iloc[:0], "no rows"),
        (lambda t: t.drop(columns=["category"]), r"missing column\(s\) category"),
        (lambda t: t.assign(track_uuid=t["track_uuid"].where(t.index != 4, None)), "row 5, "),
        (lambda t: t.assign(category=t["category"].where(t.index != 2, None)), "row 3, "),
        (lambda t: t.assign(length_m=t["length_m"].where(t.index != 6, 0.0)), "row 7, "),
    ],
)
def test_bad_annotation_file(log, change, message):
    log_dir, file = log
    edit(file, change)
    one_line_error(log_dir, file, message)


def test_mining_rows_in_any_order_are_one_scene(tmp_path):
    a = write_mining_log(tmp_path / "a", seed=1)
    b = write_mining_log(tmp_path / "b", seed=2)
    (scene_a,) = load_scenes("av2", str(a), window_s=0)
    (scene_b,) = load_scenes("av2", str(b), window_s=0)
    assert scene_a.agent_ids == scene_b.agent_ids
    assert np.array_equal(scene_a.states, scene_b.states)


def test_mining_second_ego_track(tmp_path):
    log_dir = write_mining_log(tmp_path / "log")
    file = log_dir / MINING

    def second_ego(t):
        ego = t[t["category"] == "EGO_VEHICLE"].iloc[:3].assign(track_uuid="another-ego")
        return pd.concat([t, ego], ignore_index=True)

    edit(file, second_ego)
    one_line_error(log_dir, file, "a second EGO_VEHICLE track")


def test_a_track_named_ego(tmp_path):
    log_dir = write_sensor_log(tmp_path / "log")
    file = edit(log_dir / SENSOR, lambda t: t.replace({"track_uuid": {"uuid-mover": "ego"}}))
    one_line_error(log_dir, file, r"column 'track_uuid': 'ego' is the recording car's id")


def test_mining_duplicate_ego_frame(tmp_path):
    log_dir = write_mining_log(tmp_path / "log")
    file = log_dir / MINING

    def twice(t):
        return pd.concat([t, t[t["category"] == "EGO_VEHICLE"].iloc[:1]], ignore_index=True)

    edit(file, twice)
    one_line_error(log_dir, file, "duplicate frame of its track")


@pytest.fixture
def scenario(tmp_path) -> Path:
    return write_scenario(tmp_path / "scen")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t: t.iloc[:0], "no rows"),
        (lambda t: t[t["object_type"] == "static"], r"no moving objects \(only static ones\)"),
        (
            lambda t: t.assign(num_timestamps=t["num_timestamps"].where(t.index != 8, 111)),
            r"row 9, column 'num_timestamps': differs from row 1",
        ),
        (
            lambda t: t.assign(num_timestamps=10**12),
            "column 'num_timestamps': 1e\\+12 is not a step count",
        ),
        (lambda t: t.assign(num_timestamps=0), "column 'num_timestamps': 0 is not a step count"),
        (
            lambda t: t.assign(scenario_id=t["scenario_id"].where(t.index != 3, "other")),
            r"row 4, column 'scenario_id': differs from row 1",
        ),
        (
            lambda t: t.assign(end_timestamp=t["start_timestamp"] - 1e9),
            "'end_timestamp': before 'start_timestamp'",
        ),
        (
            lambda t: t.assign(track_id=t["track_id"].where(t.index != 5, None)),
            r"row 6, column 'track_id': missing",
        ),
        (lambda t: t.replace({"track_id": {"101": "ego"}}), "'ego' is the recording car's id"),
        (lambda t: t.assign(timestep=t["timestep"] + 0.5), "column 'timestep': outside 0..109"),
        (lambda t: t.drop(columns=["velocity_x"]), r"missing column\(s\) velocity_x"),
    ],
)
def test_bad_scenario(scenario, change, message):
    edit(scenario, change)
    one_line_error(scenario, scenario, message)


def headed(table: pd.DataFrame, heading: float) -> pd.DataFrame:
    """Vehicle 101 moving at 5 m/s along 0.3 rad, its ``heading`` column set to ``heading``."""
    mover = table["track_id"] == "101"
    table.loc[mover, "velocity_x"] = 5.0 * np.cos(0.3)
    table.loc[mover, "velocity_y"] = 5.0 * np.sin(0.3)
    table.loc[mover, "heading"] = heading
    return table


def test_scenario_headings_in_degrees(scenario):
    edit(scenario, lambda t: headed(t, 0.3))
    (scene,) = load_scenes("av2", str(scenario), window_s=0)  # radians: fine
    assert scene.agent_ids.count("ego") == 1
    edit(scenario, lambda t: headed(t, float(np.degrees(0.3))))
    one_line_error(scenario, scenario, "headings disagree with the direction of motion")


def test_map_json_nested_too_deeply(log):
    """JSON nested 200,000 deep (json's decoder recurses per level): one line, no traceback."""
    log_dir, _ = log
    (map_file,) = (log_dir / "map").glob("log_map_archive_*.json")
    map_file.write_text("[" * 200_000 + "]" * 200_000)
    one_line_error(log_dir, map_file, "nested too deeply")
