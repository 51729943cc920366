"""``av2`` source: Argoverse 2 sensor-dataset logs, scenario-mining logs and motion-forecasting
scenarios.

A path is a log directory — sensor layout (``annotations.feather``) or scenario-mining layout
(``annotations_with_ego.feather``), each beside ``city_SE3_egovehicle.feather`` and
``map/log_map_archive_*.json`` —, a scenario directory or file (``scenario_*.parquet`` next to
``log_map_archive_*.json``), one of those files, or any folder holding several of them
(searched recursively; in a folder, a log or scenario that cannot be read is skipped with one
line naming it, :mod:`racbf.data.skipped`). All scenes are in the city frame of their map. ``Scene.scene_id`` is
the AV2 log id (the log folder's name) or the scenario id; agent ids are the dataset's track
ids (cuboid ``track_uuid`` / scenario ``track_id``) as strings.

The recording car is agent ``"ego"`` (:data:`EGO_ID`, ``Scene.ego_id``) in every layout, so
one id means "the recording car" whatever the file: the ego frame's origin is the centre of
the rear axle (AV2 convention), so its box centre is put :data:`EGO_REAR_AXLE_TO_CENTER_M`
ahead of it, with the box :data:`EGO_EXTENT` unless the file annotates one.

Logs: the cuboids are in the ego-vehicle frame of their own timestamp, so each is composed
with the ego pose of that timestamp (the nearest pose of ``city_SE3_egovehicle.feather``,
which is sampled far faster than the 10 Hz sweeps). Box sizes are the median annotated size.
The sweeps' jittering stamps are put on a uniform grid and the tracks interpolated onto it
(:mod:`racbf.data.resample`; its size bounds hold for every scene).
The scenario-mining file also holds the ego as one ``EGO_VEHICLE`` track (a cuboid at the
ego-frame origin with identity rotation, rows appended after all others, so the rows are
sorted by time here): it becomes agent ``"ego"`` — placed from the pose like in sensor logs,
valid at the sweeps it is annotated, with its annotated box — and is not read a second time
as a cuboid (its ``track_uuid`` is not an agent). A folder holding both annotation files is
read once, from ``annotations_with_ego.feather``. Sensor-layout rows must be in time order.

Quaternions: any finite, nonzero quaternion is normalised (q and c·q, c > 0, are the same
rotation; AV2 files hold unit quaternions up to rounding). It is scaled by its largest
component first so that e.g. 1e200 or 1e-200 entries do not overflow or underflow the norm;
a zero quaternion is an error.

Maps: ``log_map_archive_*.json`` is read with the av2 API; a file that is not JSON, JSON nested
deeper than the decoder recurses, or JSON that is not an AV2 vector map is an error naming it.

Scenarios carry no box sizes: :data:`SCENARIO_EXTENTS` gives one per object type; the ``AV``
track is the recording car, renamed ``"ego"`` and placed like in the logs. All steps (observed
history and future) are used. Scenarios also store velocities, so their headings are checked
against the direction of motion (a heading in degrees is an error).

Static objects (bollards, cones, signs; scenario types static/background/construction/
riderless bicycle/unknown) are skipped unless ``include_static``; a file with nothing else
is an error. Rows in error messages count records of the file from 1.

Data: Argoverse 2 (CC BY-NC-SA 4.0), read from the user's copy; nothing is downloaded.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from racbf.data.fitting import FitConfig
from racbf.data.resample import TimeGrid, check_scene_size, time_grid
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.data.skipped import load_each
from racbf.data.sources import (
    check_columns,
    check_finite,
    check_heading_matches_motion,
    check_positive,
    dense,
    fit_config,
    input_path,
    scene_from_tracks,
)
from racbf.errors import RacbfError
from racbf.geometry import arctan2

if TYPE_CHECKING:
    import pandas as pd

EGO_EXTENT = (4.9, 1.9)  # m, a mid-size car (Argo's Ford Fusion Hybrid is 4.87 m x 1.85 m)
EGO_REAR_AXLE_TO_CENTER_M = 1.4  # approximate, for a 2.85 m wheelbase car of that size
POSE_TOLERANCE_S = 0.05  # the nearest ego pose must be this close to a sweep
EGO_ID = "ego"  # the recording car's agent id in every AV2 layout (Scene.ego_id)
EGO_CATEGORY = "EGO_VEHICLE"  # the scenario-mining layout's track of the recording car
AV_TRACK = "AV"  # the motion-forecasting track of the recording car
SENSOR_ANNOTATIONS = "annotations.feather"
MINING_ANNOTATIONS = "annotations_with_ego.feather"  # scenario-mining layout
# a scenario grid longer than this is a corrupt num_timestamps, not a recording (AV2: 110)
MAX_SCENARIO_STEPS = 100_000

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
ANNOTATION_NUMERIC = (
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
    ego_extent: tuple[float, float] | None = None,
    fit: FitConfig | dict | None = None,
) -> list[Scene]:
    """Scenes of every AV2 log and scenario under ``path`` (see module docstring).

    ``ego_extent`` (length, width), m: the recording car's box; None takes the annotated
    ``EGO_VEHICLE`` box where the file has one, else :data:`EGO_EXTENT`.
    """
    config = fit_config(fit)
    extent = None if ego_extent is None else _extent_option(ego_extent)

    def load(found: tuple[str, Path]) -> list[Scene]:
        kind, item = found
        return [
            (load_log if kind == "log" else load_scenario)(item, include_static, extent, config)
        ]

    return load_each(path, find_av2(path), load, "AV2 log(s) and scenario(s)")


def _extent_option(value: object) -> tuple[float, float]:
    """The ``ego_extent`` option as (length, width), m."""
    try:
        length, width = (float(v) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as err:
        raise RacbfError(f"ego_extent: expected (length, width) in m, got {value!r}") from err
    return length, width


def list_av2_recordings(path: str | Path | None) -> list[str]:
    """The recordings of ``path`` (:func:`racbf.data.loader.recordings`), in :func:`find_av2`
    order: a log by its annotation file (the one :func:`load_log` reads), a scenario by its
    parquet file, so that loading one reads nothing else."""
    found = []
    for kind, item in find_av2(path):
        if kind == "log":
            mining = item / MINING_ANNOTATIONS
            item = mining if mining.is_file() else item / SENSOR_ANNOTATIONS
        found.append(str(item))
    return found


def find_av2(path: str | Path | None) -> list[tuple[str, Path]]:
    """("log", log dir) and ("scenario", parquet file) items under ``path``."""
    if path is None:
        raise RacbfError("the av2 source needs --path (a log, a scenario or a folder of them)")
    path = input_path(path)
    if path.is_file():
        if path.name in (SENSOR_ANNOTATIONS, MINING_ANNOTATIONS):
            return [("log", path.parent)]
        if path.suffix == ".parquet":
            return [("scenario", path)]
        raise RacbfError(
            f"{path}: not an AV2 {SENSOR_ANNOTATIONS}, {MINING_ANNOTATIONS} or "
            f"scenario_*.parquet file"
        )
    found = {
        p.parent for name in (SENSOR_ANNOTATIONS, MINING_ANNOTATIONS) for p in path.rglob(name)
    }
    logs = [("log", p) for p in sorted(found)]
    scenarios = [("scenario", p) for p in sorted(path.rglob("scenario_*.parquet"))]
    if not logs and not scenarios:
        raise RacbfError(
            f"{path}: no AV2 sensor logs ({SENSOR_ANNOTATIONS}), scenario-mining logs "
            f"({MINING_ANNOTATIONS}) or scenarios (scenario_*.parquet)"
        )
    return logs + scenarios


def read_table(
    path: Path,
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
    numeric: tuple[str, ...] = (),
    text: tuple[str, ...] = (),
) -> pd.DataFrame:
    """A checked feather/parquet table (pandas DataFrame) of an AV2 file.

    ``numeric`` columns must be finite numbers, ``text`` columns must have no missing value.
    """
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
    for column in text:
        missing = table[column].isna().to_numpy()
        if missing.any():
            raise RacbfError(f"{path}: row {rows[np.argmax(missing)]}, column {column!r}: missing")
    return table.reset_index(drop=True)


def _check_sorted(path: Path, stamps: np.ndarray, strict: bool) -> None:
    """Rows must not go back in time (nor repeat a time when ``strict``)."""
    step = np.diff(stamps)
    bad = (step <= 0) if strict else (step < 0)
    if bad.any():
        k = int(np.argmax(bad)) + 2
        what = "duplicate timestamp" if step[k - 2] == 0 else "time goes backwards"
        raise RacbfError(f"{path}: row {k}, column 'timestamp_ns': {what}")


def _check_unique(path: Path, table: pd.DataFrame, rows: np.ndarray, key: tuple[str, str]) -> None:
    """At most one row per (track, time) ``key``."""
    duplicate = table.duplicated(list(key)).to_numpy()
    if duplicate.any():
        raise RacbfError(f"{path}: row {rows[np.argmax(duplicate)]}: duplicate frame of its track")


def _rotations(path: Path, quat_wxyz: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[R, 3, 3]`` of scalar-first quaternions ``[R, 4]`` (file rows [R])."""
    from av2.geometry.geometry import quat_to_mat

    # scale by the largest component before the norm: |q|² of 1e200 (1e-200) over(under)flows
    scale = np.abs(quat_wxyz).max(axis=1)
    bad = ~np.isfinite(scale) | (scale == 0)
    if bad.any():
        k = int(np.argmax(bad))
        what = "zero quaternion" if scale[k] == 0 else "quaternion not finite"
        raise RacbfError(f"{path}: row {rows[k]}, columns 'qw'..'qz': {what}")
    unit = quat_wxyz / scale[:, None]
    return quat_to_mat(unit / np.linalg.norm(unit, axis=1, keepdims=True))


def yaw_of(rotation: np.ndarray) -> np.ndarray:
    """Heading (rotation about z) of rotation matrices ``[..., 3, 3]`` (the same bytes in
    every process: :func:`racbf.geometry.arctan2`)."""
    return arctan2(rotation[..., 1, 0], rotation[..., 0, 0])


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
    except RecursionError as err:  # json's decoder recurses once per nesting level
        raise RacbfError(f"{path}: not an AV2 vector map (JSON nested too deeply)") from err
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:
        raise RacbfError(f"{path}: not an AV2 vector map ({type(err).__name__}: {err})") from err
    return SceneMap(areas, lanes, crossings)


def _map_file(folder: Path) -> Path | None:
    found = sorted(folder.glob("log_map_archive_*.json"))
    return found[0] if found else None


def read_annotations(file: Path) -> tuple[pd.DataFrame, np.ndarray]:
    """The checked cuboid table of a log, in time order, and the file row of each ``[R]``."""
    ann = read_table(
        file, ANNOTATION_COLUMNS, numeric=ANNOTATION_NUMERIC, text=("track_uuid", "category")
    )
    rows = np.arange(len(ann)) + 1
    for column in ("length_m", "width_m"):
        check_positive(str(file), ann[column].to_numpy(np.float64), column, rows)
    if file.name == MINING_ANNOTATIONS:
        # this layout appends the ego's rows after all the others; in time order, a track's
        # category is that of its first frame (nothing else below depends on the order)
        order = np.argsort(ann["timestamp_ns"].to_numpy(), kind="stable")
        ann, rows = ann.iloc[order].reset_index(drop=True), rows[order]
    else:
        _check_sorted(file, ann["timestamp_ns"].to_numpy(), strict=False)
    return ann, rows


def load_log(
    log_dir: Path, include_static: bool, ego_extent: tuple[float, float] | None, fit: FitConfig
) -> Scene:
    """One sensor or scenario-mining log -> Scene in the city frame, the recording car ``"ego"``."""
    file = log_dir / MINING_ANNOTATIONS
    if not file.is_file():
        file = log_dir / SENSOR_ANNOTATIONS
    ann, rows = read_annotations(file)
    category = ann["category"].to_numpy(str)
    is_ego = category == EGO_CATEGORY
    keep = ~is_ego & (~np.isin(category, SENSOR_STATIC) | include_static)
    if not keep.any():
        what = "objects" if include_static else "moving objects (only static ones)"
        raise RacbfError(f"{file}: no {what} besides the ego")
    objects, obj_rows, ego, ego_rows = ann[keep], rows[keep], ann[is_ego], rows[is_ego]
    _check_ego_rows(file, objects, obj_rows, ego, ego_rows)
    _check_unique(file, objects, obj_rows, ("track_uuid", "timestamp_ns"))
    _check_unique(file, ego, ego_rows, ("track_uuid", "timestamp_ns"))
    ego_ns = ego["timestamp_ns"].to_numpy() if len(ego) else objects["timestamp_ns"].to_numpy()
    stamps = np.unique(np.concatenate([objects["timestamp_ns"].to_numpy(), ego_ns]))
    grid = time_grid(str(file), (stamps - stamps[0]) / 1e9, "timestamp_ns")
    ego_rot, ego_t = _ego_poses(log_dir / "city_SE3_egovehicle.feather", stamps)
    sweep = np.searchsorted(stamps, objects["timestamp_ns"].to_numpy())
    data, valid, tracks, types, extents = _city_tracks(
        file, objects, obj_rows, sweep, grid, (ego_rot, ego_t)
    )
    at = np.unique(np.searchsorted(stamps, ego_ns))  # sweeps where the ego is annotated
    ego_xy, ego_yaw, ego_valid = _ego_track(ego_rot[at], ego_t[at], at, grid)
    if ego_extent is None:
        box = ego[["length_m", "width_m"]].to_numpy(np.float64)
        ego_extent = tuple(np.median(box, axis=0)) if len(box) else EGO_EXTENT
    return scene_from_tracks(
        log_dir.name,
        grid.dt,
        np.concatenate([data[..., :2], ego_xy[None]]),
        np.concatenate([data[..., 2], ego_yaw[None]]),
        np.concatenate([valid, ego_valid[None]]),
        [*tracks, EGO_ID],
        [*types, "vehicle"],
        np.concatenate([extents, [ego_extent]]),
        read_map(_map_file(log_dir / "map")),
        fit,
        ego_id=EGO_ID,
        source=str(file),
    )


def _check_ego_rows(
    file: Path, objects: pd.DataFrame, obj_rows: np.ndarray, ego: pd.DataFrame, ego_rows: np.ndarray
) -> None:
    """One ``EGO_VEHICLE`` track at most, and no cuboid track already named ``"ego"``."""
    uuids = ego["track_uuid"].to_numpy(str)
    if len(set(uuids)) > 1:
        k = int(np.argmax(uuids != uuids[0]))
        raise RacbfError(
            f"{file}: row {ego_rows[k]}: a second {EGO_CATEGORY} track ({str(uuids[k])!r} after "
            f"{str(uuids[0])!r}); a log has one recording car"
        )
    names = objects["track_uuid"].to_numpy(str)
    clash = (names == EGO_ID) | np.isin(names, uuids)
    if clash.any():
        k = int(np.argmax(clash))
        raise RacbfError(
            f"{file}: row {obj_rows[k]}, column 'track_uuid': {str(names[k])!r} is the recording "
            f"car's id"
        )


def _city_tracks(
    file: Path,
    objects: pd.DataFrame,
    rows: np.ndarray,
    sweep: np.ndarray,
    grid: TimeGrid,
    ego_pose: tuple[np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, list[str], list[str], np.ndarray]:
    """Cuboids (rows ``[R]``, in the ego frame of their sweep ``[R]``) -> city-frame tracks,
    interpolated from the K sweeps onto the uniform ``grid``.

    ``ego_pose``: rotation ``[K, 3, 3]`` and translation ``[K, 3]`` of the K sweeps.

    Returns (``[A, T, 5]`` x, y, yaw, length, width; valid ``[A, T]``; A track ids; A types;
    extents ``[A, 2]``, the median annotated box).
    """
    ego_rot, ego_t = ego_pose
    rot = _rotations(file, objects[["qw", "qx", "qy", "qz"]].to_numpy(np.float64), rows)
    city_rot = ego_rot[sweep] @ rot
    centre = objects[["tx_m", "ty_m", "tz_m"]].to_numpy(np.float64)
    city = np.einsum("rab,rb->ra", ego_rot[sweep], centre) + ego_t[sweep]
    tracks, agent = np.unique(objects["track_uuid"].to_numpy(str), return_inverse=True)
    box = objects[["length_m", "width_m"]].to_numpy(np.float64)
    values = np.column_stack([city[:, :2], yaw_of(city_rot), box])
    data, valid = grid.scatter(agent, sweep, values, len(tracks), angles=(2,))
    category = objects["category"].to_numpy(str)
    first = {a: c for a, c in zip(agent[::-1], category[::-1], strict=True)}
    types = [SENSOR_TYPES.get(first[a], "other") for a in range(len(tracks))]
    extents = np.array([np.median(box[agent == a], axis=0) for a in range(len(tracks))])
    return data, valid, [str(t) for t in tracks], types, extents.reshape(-1, 2)


def _ego_poses(file: Path, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego rotation ``[K, 3, 3]`` and translation ``[K, 3]`` (city frame) at each sweep time."""
    poses = read_table(file, POSE_COLUMNS, numeric=POSE_COLUMNS)
    times = poses["timestamp_ns"].to_numpy()
    _check_sorted(file, times, strict=True)
    if len(times) == 1:
        idx = np.zeros(len(stamps), dtype=np.int64)
    else:
        idx = np.clip(np.searchsorted(times, stamps), 1, len(times) - 1)
        before = np.abs(times[idx - 1] - stamps) <= np.abs(times[idx] - stamps)
        idx = np.where(before, idx - 1, idx)
    gap = np.abs(times[idx] - stamps) / 1e9
    if np.any(gap > POSE_TOLERANCE_S):
        k = int(np.argmax(gap))
        raise RacbfError(
            f"{file}: no ego pose within {POSE_TOLERANCE_S} s of sweep timestamp_ns {stamps[k]}"
        )
    quat = poses[["qw", "qx", "qy", "qz"]].to_numpy(np.float64)[idx]
    rot = _rotations(file, quat, idx + 1)
    return rot, poses[["tx_m", "ty_m", "tz_m"]].to_numpy(np.float64)[idx]


def _ego_track(
    rot: np.ndarray, t: np.ndarray, sweep: np.ndarray, grid: TimeGrid
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recording car's box centre ``[T, 2]``, yaw ``[T]`` and valid ``[T]`` on ``grid``.

    ``rot [S, 3, 3]`` and ``t [S, 3]`` are its rear-axle poses at the sweeps ``sweep [S]``.
    """
    centre = t[:, :2] + EGO_REAR_AXLE_TO_CENTER_M * rot[:, :2, 0]
    values = np.column_stack([centre, yaw_of(rot)])
    data, valid = grid.scatter(np.zeros_like(sweep), sweep, values, 1, angles=(2,))
    return data[0, :, :2], data[0, :, 2], valid[0]


SCENARIO_NUMERIC = (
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


def load_scenario(
    file: Path, include_static: bool, ego_extent: tuple[float, float] | None, fit: FitConfig
) -> Scene:
    """One motion-forecasting scenario -> Scene; box sizes from :data:`SCENARIO_EXTENTS`."""
    table = read_table(
        file,
        SCENARIO_COLUMNS,
        SCENARIO_OPTIONAL,
        SCENARIO_NUMERIC,
        text=("track_id", "object_type", "scenario_id"),
    )
    rows = np.arange(len(table)) + 1
    kinds = table["object_type"].to_numpy(str)
    unknown = ~np.isin(kinds, list(SCENARIO_EXTENTS))
    if unknown.any():
        k = int(np.argmax(unknown))
        raise RacbfError(
            f"{file}: row {rows[k]}, column 'object_type': unknown type {str(kinds[k])!r}"
        )
    num_steps, dt, scene_id = _scenario_header(file, table, rows)
    keep = np.isin(kinds, SCENARIO_DYNAMIC) | include_static
    if not keep.any():
        raise RacbfError(f"{file}: no moving objects (only static ones)")
    table, rows, kinds = table[keep], rows[keep], kinds[keep]
    step = table["timestep"].to_numpy()
    bad = (step < 0) | (step >= num_steps) | (step != np.round(step))
    if bad.any():
        raise RacbfError(
            f"{file}: row {rows[np.argmax(bad)]}, column 'timestep': outside 0..{num_steps - 1}"
        )
    _check_unique(file, table, rows, ("track_id", "timestep"))
    track_id = table["track_id"].to_numpy(str)
    if (track_id == EGO_ID).any() and (track_id == AV_TRACK).any():
        raise RacbfError(
            f"{file}: row {rows[np.argmax(track_id == EGO_ID)]}, column 'track_id': "
            f"{EGO_ID!r} is the recording car's id ({AV_TRACK!r})"
        )
    ids = np.where(track_id == AV_TRACK, EGO_ID, track_id)
    tracks, agent = np.unique(ids, return_inverse=True)
    columns = ["position_x", "position_y", "heading", "velocity_x", "velocity_y"]
    values = table[columns].to_numpy(np.float64)
    check_scene_size(str(file), len(tracks), num_steps)
    data, valid = dense(agent, step.astype(np.int64), values, len(tracks), num_steps)
    check_heading_matches_motion(str(file), data[..., 2], data[..., 3:5], valid)
    kind_of = dict(zip(agent, kinds, strict=True))
    types = [SCENARIO_EXTENTS[kind_of[a]][0] for a in range(len(tracks))]
    extents = np.array([SCENARIO_EXTENTS[kind_of[a]][1] for a in range(len(tracks))], float)
    if EGO_ID in tracks:
        e = int(np.searchsorted(tracks, EGO_ID))
        heading = np.stack([np.cos(data[e, :, 2]), np.sin(data[e, :, 2])], -1)
        data[e, :, :2] += EGO_REAR_AXLE_TO_CENTER_M * heading
        types[e], extents[e] = "vehicle", ego_extent or EGO_EXTENT
    return scene_from_tracks(
        scene_id,
        dt,
        data[..., :2],
        data[..., 2],
        valid,
        [str(t) for t in tracks],
        types,
        extents.reshape(-1, 2),
        read_map(_map_file(file.parent)),
        fit,
        ego_id=EGO_ID,
        source=str(file),
    )


def _scenario_header(file: Path, table: pd.DataFrame, rows: np.ndarray) -> tuple[int, float, str]:
    """(num_steps, dt s, scenario id): the per-scenario columns, equal on every row."""
    for column in ("scenario_id", "num_timestamps", "start_timestamp", "end_timestamp"):
        values = table[column].to_numpy()
        differs = values != values[0]
        if differs.any():
            raise RacbfError(
                f"{file}: row {rows[np.argmax(differs)]}, column {column!r}: differs from row 1 "
                f"(one scenario per file)"
            )
    num_steps = float(table["num_timestamps"].iloc[0])
    if not (1 <= num_steps <= MAX_SCENARIO_STEPS and num_steps == round(num_steps)):
        raise RacbfError(
            f"{file}: column 'num_timestamps': {num_steps:g} is not a step count "
            f"(1..{MAX_SCENARIO_STEPS})"
        )
    span_ns = float(table["end_timestamp"].iloc[0] - table["start_timestamp"].iloc[0])
    if span_ns < 0:
        raise RacbfError(f"{file}: column 'end_timestamp': before 'start_timestamp'")
    num_steps = int(num_steps)
    dt = round(span_ns / 1e9 / max(num_steps - 1, 1), 6) if span_ns > 0 else 0.1
    return num_steps, dt, str(table["scenario_id"].iloc[0])
