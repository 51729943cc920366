"""``av2`` source: Argoverse 2 sensor-dataset logs and motion-forecasting scenarios.

A path is a sensor log directory (``annotations.feather``, ``city_SE3_egovehicle.feather``,
``map/log_map_archive_*.json``), a scenario directory or file (``scenario_*.parquet`` next to
``log_map_archive_*.json``), or any folder holding several of them (searched recursively).
All scenes are in the city frame of their map.

Sensor logs: the cuboids of ``annotations.feather`` are in the ego-vehicle frame of their own
timestamp, so each is composed with the ego pose of that timestamp (the nearest pose of
``city_SE3_egovehicle.feather``, which is sampled far faster than the 10 Hz sweeps). The
recording car is agent ``"ego"``: the ego frame's origin is the centre of the rear axle (AV2
convention), so its box centre is put :data:`EGO_REAR_AXLE_TO_CENTER_M` ahead of it, with the
box :data:`EGO_EXTENT`. Box sizes of the others are their median annotated size.

Scenarios carry no box sizes: :data:`SCENARIO_EXTENTS` gives one per object type; the ``AV``
track is the recording car, renamed ``"ego"`` and placed like in the sensor logs. All 110 steps
(observed history and future) are used.

Static objects (bollards, cones, signs; scenario types static/background/construction/
riderless bicycle/unknown) are skipped unless ``include_static``. Rows in error messages count
records from 1.

Data: Argoverse 2 (CC BY-NC-SA 4.0), read from the user's copy; nothing is downloaded.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from racbf.data.fitting import FitConfig
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.data.sources import (
    check_columns,
    check_finite,
    check_positive,
    dense,
    fit_config,
    scene_from_tracks,
    time_grid,
)
from racbf.errors import RacbfError

EGO_EXTENT = (4.9, 1.9)  # m, a mid-size car (Argo's Ford Fusion Hybrid is 4.87 m x 1.85 m)
EGO_REAR_AXLE_TO_CENTER_M = 1.4  # approximate, for a 2.85 m wheelbase car of that size
POSE_TOLERANCE_S = 0.05  # the nearest ego pose must be this close to a sweep

ANNOTATION_COLUMNS = (
    "timestamp_ns",
    "track_uuid",
    "category",
    "length_m",
    "width_m",
    "height_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "tx_m",
    "ty_m",
    "tz_m",
    "num_interior_pts",
)
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
SCENARIO_COLUMNS = (
    "observed",
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "scenario_id",
    "start_timestamp",
    "end_timestamp",
    "num_timestamps",
    "focal_track_id",
    "city",
)
SCENARIO_OPTIONAL = ("map_id", "slice_id")

SENSOR_TYPES = {
    **dict.fromkeys(
        (
            "REGULAR_VEHICLE",
            "LARGE_VEHICLE",
            "BUS",
            "BOX_TRUCK",
            "TRUCK",
            "TRUCK_CAB",
            "SCHOOL_BUS",
            "ARTICULATED_BUS",
            "RAILED_VEHICLE",
        ),
        "vehicle",
    ),
    **dict.fromkeys(("PEDESTRIAN", "OFFICIAL_SIGNALER"), "pedestrian"),
    **dict.fromkeys(("BICYCLIST", "MOTORCYCLIST", "WHEELED_RIDER"), "cyclist"),
    # trailers move with their tractor: "other", so they never form a pair with it
    **dict.fromkeys(
        (
            "VEHICULAR_TRAILER",
            "BICYCLE",
            "MOTORCYCLE",
            "WHEELED_DEVICE",
            "STROLLER",
            "WHEELCHAIR",
            "DOG",
            "ANIMAL",
        ),
        "other",
    ),
}
SENSOR_STATIC = (
    "BOLLARD",
    "CONSTRUCTION_CONE",
    "CONSTRUCTION_BARREL",
    "SIGN",
    "STOP_SIGN",
    "MOBILE_PEDESTRIAN_CROSSING_SIGN",
    "MESSAGE_BOARD_TRAILER",
    "TRAFFIC_LIGHT_TRAILER",
)

# object_type -> (Scene type, (length, width) m); the last four are static objects
SCENARIO_EXTENTS = {
    "vehicle": ("vehicle", (4.5, 2.0)),
    "bus": ("vehicle", (12.0, 2.6)),
    "pedestrian": ("pedestrian", (0.7, 0.7)),
    "cyclist": ("cyclist", (2.0, 0.7)),
    "motorcyclist": ("cyclist", (2.2, 0.9)),
    "riderless_bicycle": ("other", (1.8, 0.6)),
    "static": ("other", (1.0, 1.0)),
    "background": ("other", (1.0, 1.0)),
    "construction": ("other", (1.0, 1.0)),
    "unknown": ("other", (1.0, 1.0)),
}
SCENARIO_DYNAMIC = ("vehicle", "bus", "pedestrian", "cyclist", "motorcyclist")


def load_av2_scenes(
    path: str | Path,
    include_static: bool = False,
    ego_extent: tuple[float, float] = EGO_EXTENT,
    fit: FitConfig | dict | None = None,
) -> list[Scene]:
    """Scenes of every AV2 sensor log and scenario under ``path`` (see module docstring)."""
    config = fit_config(fit)
    scenes = []
    for kind, item in find_av2(path):
        load = load_sensor_log if kind == "sensor" else load_scenario
        scenes.append(load(item, include_static, tuple(ego_extent), config))
    return scenes


def find_av2(path: str | Path | None) -> list[tuple[str, Path]]:
    """("sensor", log dir) and ("scenario", parquet file) items under ``path``."""
    if path is None:
        raise RacbfError("the av2 source needs --path (a log, a scenario or a folder of them)")
    path = Path(path)
    if path.is_file():
        if path.name == "annotations.feather":
            return [("sensor", path.parent)]
        if path.suffix == ".parquet":
            return [("scenario", path)]
        raise RacbfError(f"{path}: not an AV2 annotations.feather or scenario_*.parquet file")
    if not path.is_dir():
        raise RacbfError(f"{path}: no such file or directory")
    logs = [("sensor", p.parent) for p in sorted(path.rglob("annotations.feather"))]
    scenarios = [("scenario", p) for p in sorted(path.rglob("scenario_*.parquet"))]
    if not logs and not scenarios:
        raise RacbfError(f"{path}: no AV2 sensor logs (annotations.feather) or scenarios")
    return logs + scenarios


def read_table(
    path: Path,
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
    numeric: tuple[str, ...] = (),
):
    """A checked feather/parquet table (pandas DataFrame) of an AV2 file."""
    import pandas as pd

    if not path.is_file():
        raise RacbfError(f"{path}: missing file")
    if path.stat().st_size == 0:
        raise RacbfError(f"{path}: empty file")
    reader = pd.read_parquet if path.suffix == ".parquet" else pd.read_feather
    try:
        table = reader(path)
    except Exception as err:  # pyarrow raises many types for a corrupt file
        kind = "parquet" if path.suffix == ".parquet" else "feather"
        raise RacbfError(
            f"{path}: not a valid {kind} file ({' '.join(str(err).split())[:200]})"
        ) from err
    check_columns(str(path), list(table.columns), required + optional, extra_ok=False)
    check_columns(str(path), list(table.columns), required, extra_ok=True)
    if len(table) == 0:
        raise RacbfError(f"{path}: no rows")
    rows = np.arange(len(table)) + 1
    for column in numeric:
        if not pd.api.types.is_numeric_dtype(table[column]) or table[column].dtype == bool:
            raise RacbfError(
                f"{path}: column {column!r}: expected numbers, found {table[column].dtype}"
            )
        check_finite(str(path), table[column].to_numpy(np.float64), column, rows)
    return table


def _check_sorted(path: Path, stamps: np.ndarray, strict: bool) -> None:
    """Rows must not go back in time (nor repeat a time when ``strict``)."""
    step = np.diff(stamps)
    bad = (step <= 0) if strict else (step < 0)
    if bad.any():
        k = int(np.argmax(bad)) + 2
        what = "duplicate timestamp" if step[k - 2] == 0 else "time goes backwards"
        raise RacbfError(f"{path}: row {k}, column 'timestamp_ns': {what}")


def _rotations(path: Path, quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[R, 3, 3]`` of scalar-first quaternions ``[R, 4]``."""
    from av2.geometry.geometry import quat_to_mat

    norm = np.linalg.norm(quat_wxyz, axis=1)
    if np.any(norm < 1e-6):
        k = int(np.argmax(norm < 1e-6)) + 1
        raise RacbfError(f"{path}: row {k}, columns 'qw'..'qz': zero quaternion")
    return quat_to_mat(quat_wxyz / norm[:, None])


def yaw_of(rotation: np.ndarray) -> np.ndarray:
    """Heading (rotation about z) of rotation matrices ``[..., 3, 3]``."""
    return np.arctan2(rotation[..., 1, 0], rotation[..., 0, 0])


def read_map(path: Path | None) -> SceneMap | None:
    """A :class:`SceneMap` (2-D, city frame) from an AV2 ``log_map_archive_*.json``."""
    if path is None:
        return None
    from av2.map.map_api import ArgoverseStaticMap

    try:
        static = ArgoverseStaticMap.from_json(path)
        lanes = [
            Lane(
                static.get_lane_segment_centerline(k)[:, :2],
                seg.left_lane_boundary.xyz[:, :2],
                seg.right_lane_boundary.xyz[:, :2],
                str(k),
            )
            for k, seg in static.vector_lane_segments.items()
        ]
        areas = [a.xyz[:, :2] for a in static.vector_drivable_areas.values()]
        crossings = [c.polygon[:, :2] for c in static.vector_pedestrian_crossings.values()]
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise RacbfError(f"{path}: not valid JSON ({err})") from err
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:
        raise RacbfError(f"{path}: not an AV2 vector map ({type(err).__name__}: {err})") from err
    return SceneMap(areas, lanes, crossings)


def _map_file(folder: Path) -> Path | None:
    found = sorted(folder.glob("log_map_archive_*.json"))
    return found[0] if found else None


def load_sensor_log(
    log_dir: Path, include_static: bool, ego_extent: tuple[float, float], fit: FitConfig
) -> Scene:
    """One sensor log -> Scene in the city frame, with the recording car as ``"ego"``."""
    file = log_dir / "annotations.feather"
    numeric = (
        "timestamp_ns",
        "length_m",
        "width_m",
        "qw",
        "qx",
        "qy",
        "qz",
        "tx_m",
        "ty_m",
        "tz_m",
    )
    ann = read_table(file, ANNOTATION_COLUMNS, numeric=numeric)
    rows = np.arange(len(ann)) + 1
    for column in ("length_m", "width_m"):
        check_positive(str(file), ann[column].to_numpy(np.float64), column, rows)
    _check_sorted(file, ann["timestamp_ns"].to_numpy(), strict=False)
    keep = ~ann["category"].isin(SENSOR_STATIC).to_numpy() | include_static
    ann, rows = ann[keep], rows[keep]
    duplicate = ann.duplicated(["track_uuid", "timestamp_ns"]).to_numpy()
    if duplicate.any():
        raise RacbfError(f"{file}: row {rows[np.argmax(duplicate)]}: duplicate frame of its track")
    stamps, sweep = np.unique(ann["timestamp_ns"].to_numpy(), return_inverse=True)
    dt, step = time_grid(str(file), (stamps - stamps[0]) / 1e9, "timestamp_ns")
    ego_rot, ego_t = _ego_poses(log_dir / "city_SE3_egovehicle.feather", stamps)
    # cuboid (ego frame of its sweep) -> city frame
    rot = _rotations(file, ann[["qw", "qx", "qy", "qz"]].to_numpy(np.float64))
    city_rot = ego_rot[sweep] @ rot
    centre = ann[["tx_m", "ty_m", "tz_m"]].to_numpy(np.float64)
    city = np.einsum("rab,rb->ra", ego_rot[sweep], centre) + ego_t[sweep]
    tracks, agent = np.unique(ann["track_uuid"].to_numpy(str), return_inverse=True)
    values = np.column_stack([city[:, :2], yaw_of(city_rot), ann[["length_m", "width_m"]]])
    num_steps = int(step[-1]) + 1
    data, valid = dense(agent, step[sweep], values, len(tracks), num_steps)
    first = {a: c for a, c in zip(agent[::-1], ann["category"].to_numpy(str)[::-1], strict=True)}
    types = [SENSOR_TYPES.get(first[a], "other") for a in range(len(tracks))]
    extents = np.array([np.median(values[agent == a, 3:5], axis=0) for a in range(len(tracks))])
    ego_xy, ego_yaw, ego_valid = _ego_track(ego_rot, ego_t, step, num_steps)
    return scene_from_tracks(
        log_dir.name,
        dt,
        np.concatenate([data[..., :2], ego_xy[None]]),
        np.concatenate([data[..., 2], ego_yaw[None]]),
        np.concatenate([valid, ego_valid[None]]),
        [*tracks, "ego"],
        [*types, "vehicle"],
        np.concatenate([extents.reshape(-1, 2), [ego_extent]]),
        read_map(_map_file(log_dir / "map")),
        fit,
    )


def _ego_poses(file: Path, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego rotation ``[K, 3, 3]`` and translation ``[K, 3]`` (city frame) at each sweep time."""
    poses = read_table(file, POSE_COLUMNS, numeric=POSE_COLUMNS)
    times = poses["timestamp_ns"].to_numpy()
    _check_sorted(file, times, strict=True)
    idx = np.clip(np.searchsorted(times, stamps), 1, len(times) - 1)
    idx = np.where(np.abs(times[idx - 1] - stamps) <= np.abs(times[idx] - stamps), idx - 1, idx)
    if len(times) == 1:
        idx = np.zeros_like(stamps)
    gap = np.abs(times[idx] - stamps) / 1e9
    if np.any(gap > POSE_TOLERANCE_S):
        k = int(np.argmax(gap))
        raise RacbfError(f"{file}: no ego pose within {POSE_TOLERANCE_S} s of sweep {stamps[k]}")
    rot = _rotations(file, poses[["qw", "qx", "qy", "qz"]].to_numpy(np.float64)[idx])
    return rot, poses[["tx_m", "ty_m", "tz_m"]].to_numpy(np.float64)[idx]


def _ego_track(rot: np.ndarray, t: np.ndarray, step: np.ndarray, num_steps: int):
    """The recording car's box centre ``[T, 2]``, yaw ``[T]`` and valid ``[T]``."""
    centre = t[:, :2] + EGO_REAR_AXLE_TO_CENTER_M * rot[:, :2, 0]
    values = np.column_stack([centre, yaw_of(rot)])
    data, valid = dense(np.zeros_like(step), step, values, 1, num_steps)
    return data[0, :, :2], data[0, :, 2], valid[0]


def load_scenario(
    file: Path, include_static: bool, ego_extent: tuple[float, float], fit: FitConfig
) -> Scene:
    """One motion-forecasting scenario -> Scene; box sizes from :data:`SCENARIO_EXTENTS`."""
    numeric = (
        "timestep",
        "position_x",
        "position_y",
        "heading",
        "velocity_x",
        "velocity_y",
        "start_timestamp",
        "end_timestamp",
        "num_timestamps",
    )
    table = read_table(file, SCENARIO_COLUMNS, SCENARIO_OPTIONAL, numeric)
    rows = np.arange(len(table)) + 1
    kinds = table["object_type"].to_numpy(str)
    unknown = ~np.isin(kinds, list(SCENARIO_EXTENTS))
    if unknown.any():
        k = int(np.argmax(unknown))
        raise RacbfError(f"{file}: row {rows[k]}, column 'object_type': unknown type {kinds[k]!r}")
    keep = np.isin(kinds, SCENARIO_DYNAMIC) | include_static
    table, rows, kinds = table[keep], rows[keep], kinds[keep]
    num_steps = int(table["num_timestamps"].iloc[0])
    step = table["timestep"].to_numpy()
    bad = (step < 0) | (step >= num_steps) | (step != np.round(step))
    if bad.any():
        raise RacbfError(
            f"{file}: row {rows[np.argmax(bad)]}, column 'timestep': outside 0..{num_steps - 1}"
        )
    duplicate = table.duplicated(["track_id", "timestep"]).to_numpy()
    if duplicate.any():
        raise RacbfError(f"{file}: row {rows[np.argmax(duplicate)]}: duplicate frame of its track")
    span_ns = float(table["end_timestamp"].iloc[0] - table["start_timestamp"].iloc[0])
    dt = round(span_ns / 1e9 / max(num_steps - 1, 1), 6) if span_ns > 0 else 0.1
    ids = np.array(["ego" if t == "AV" else t for t in table["track_id"].to_numpy(str)])
    tracks, agent = np.unique(ids, return_inverse=True)
    values = table[["position_x", "position_y", "heading"]].to_numpy(np.float64)
    data, valid = dense(agent, step.astype(np.int64), values, len(tracks), num_steps)
    kind_of = dict(zip(agent, kinds, strict=True))
    types = [SCENARIO_EXTENTS[kind_of[a]][0] for a in range(len(tracks))]
    extents = np.array([SCENARIO_EXTENTS[kind_of[a]][1] for a in range(len(tracks))])
    if "ego" in tracks:
        e = int(np.searchsorted(tracks, "ego"))
        heading = np.stack([np.cos(data[e, :, 2]), np.sin(data[e, :, 2])], -1)
        data[e, :, :2] += EGO_REAR_AXLE_TO_CENTER_M * heading
        types[e], extents[e] = "vehicle", ego_extent
    scene_id = str(table["scenario_id"].iloc[0])
    return scene_from_tracks(
        scene_id,
        dt,
        data[..., :2],
        data[..., 2],
        valid,
        list(tracks),
        types,
        extents.reshape(-1, 2),
        read_map(_map_file(file.parent)),
        fit,
    )
