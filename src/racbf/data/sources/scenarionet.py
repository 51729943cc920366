"""``scenarionet`` source: ScenarioNet / MetaDrive scene pickles (nuScenes, Waymo, ... converted).

A path is one scene pickle, or a folder searched recursively for ``*.pkl``. A folder holding
ScenarioNet's ``dataset_summary.pkl`` takes its scene list from it instead: the summary's keys
are scene file names, ``dataset_mapping.pkl`` (optional) maps a file name to its folder
relative to the summary's folder. A key must be a bare file name ending in ``.pkl`` (a key
with a folder in it, ``..`` or an absolute path is an error naming the summary), and a folder
of the mapping must be relative; it may lead out of the summary's folder, as ScenarioNet's
``combine_dataset`` writes it (``../part_0``: a combined dataset points at the datasets it
combines). The two index files are never read as scenes. Files are
loaded in sorted path order. Every pickle goes through the restricted unpickler of
:mod:`racbf.data.safe_pickle`; ScenarioNet's ``ScenarioDescription`` (a ``dict`` subclass) is
read as a plain ``dict``.

Scene: ``scene_id`` is ``metadata.scenario_id`` (else the top-level ``id``); ``dataset`` is
``"scenarionet/<metadata.dataset>"`` (e.g. ``scenarionet/nuscenes``, ``scenarionet/waymo``;
files without ``metadata`` name it in their file name, ``sd_<dataset>_<id>.pkl``, else it is
``"scenarionet"``); ``dt`` comes from
``metadata.ts`` (older files: top-level ``ts``). Agents are the ``VEHICLE``, ``PEDESTRIAN`` and
``CYCLIST`` tracks (:data:`AGENT_TYPES`), with the track ids of the file as strings; static
objects (:data:`STATIC_TYPES`: cones, barriers, ...) are skipped; other types are "other". The
ego is ``metadata.sdc_id`` (older files: top-level ``sdc_track_index``), one of the tracks.
State fields are masked with ``valid`` (the rest is zero padding); positions stay in the
dataset's frame, as float64 (Waymo frames reach ~2e4 m from their origin). A track's extent is
the median ``length``/``width`` (or ``size``) over its valid steps; a vehicle's or cyclist's
length is its longer side (the nuScenes ego of ScenarioNet has the two swapped). ScenarioNet's
nuScenes converter stores the ego's ``ego_pose`` (or CAN-bus pose) translation, which is the
midpoint of the rear axle (nuScenes convention), while every other track is a box centre: in a
``scenarionet/nuscenes`` scene the ego is moved
:data:`~racbf.data.sources.nuscenes.EGO_REAR_AXLE_TO_CENTER_M` ahead along its heading, as the
``nuscenes`` source does. Waymo's SDC track is already a box centre.

The time stamps are put on a uniform grid and the tracks interpolated onto it
(:mod:`racbf.data.resample`: Waymo's uneven spacings of 0.099–0.1 s are absorbed; a missing
step stays invalid; at most :data:`~racbf.data.resample.MAX_STEPS` steps and
:data:`~racbf.data.resample.MAX_TRACK_STEPS` tracks × steps, checked before allocating).

In a folder, a file that cannot be read is skipped with one line naming it
(:mod:`racbf.data.skipped`).

Checks: recorded headings must agree with the recorded velocities (a file in degrees fails),
positions, headings and velocities must be finite where valid (a "row" in those messages is a
time step, from 0), and a scene needs a vehicle.

Map: lanes are the ``LANE_*`` and ``UNKNOWN`` features, centreline = ``polyline`` in file order
(the direction of travel); lane boundaries are not read (Waymo's refer to road-line features
by index ranges; nuScenes has none), so they are None. Lanes of fewer than two points are
skipped. Drivable areas: a lane's ``polygon`` where it has one (nuScenes); otherwise (Waymo has
no drivable polygons) its centreline buffered by a half-width — the median over the lane of
the nearer of MetaDrive's two boundary distances (``width [N, 2]``), clipped to
:data:`HALF_WIDTH_RANGE_M` because a side without a painted line measures to a far road edge,
or ``lane_half_width`` where the lane has no ``width`` — so drivable area is an approximation
there. Crossings: ``CROSSWALK`` / ``CROSS_WALK`` polygons (or polylines). Features whose
``type`` is not a known string are skipped.

Options: ``fit`` (the Bézier fit, :class:`~racbf.data.fitting.FitConfig` or a dict of its
fields) and ``lane_half_width`` (m, ``-o lane_half_width=1.8``).

Data: whatever the user converted; nothing is downloaded.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from racbf.data.fitting import FitConfig
from racbf.data.resample import TimeGrid, time_grid
from racbf.data.safe_pickle import load_pickle
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.data.skipped import load_each
from racbf.data.sources import (
    check_finite,
    check_heading_matches_motion,
    fit_config,
    input_path,
    scene_from_tracks,
)
from racbf.data.sources.nuscenes import EGO_REAR_AXLE_TO_CENTER_M
from racbf.errors import RacbfError

NUSCENES = "scenarionet/nuscenes"  # the dataset label whose ego is a rear-axle pose
SUMMARY_FILE = "dataset_summary.pkl"
MAPPING_FILE = "dataset_mapping.pkl"

# ScenarioNet's scene class is a dict subclass without state of its own: read it as a dict
DESCRIPTION_GLOBALS = {
    (module, "ScenarioDescription"): dict
    for module in ("metadrive.scenario.scenario_description", "metadrive.scenario")
}

AGENT_TYPES = {"VEHICLE": "vehicle", "PEDESTRIAN": "pedestrian", "CYCLIST": "cyclist"}
STATIC_TYPES = (
    "TRAFFIC_CONE",
    "TRAFFIC_BARRIER",
    "TRAFFIC_OBJECT",
    "TRAFFIC_LIGHT",
    "GROUND_PLANE",
    "BUILDING",
)
LONG_TYPES = ("vehicle", "cyclist")  # boxes whose length is the longer side
CROSSING_TYPES = ("CROSSWALK", "CROSS_WALK")

DEFAULT_LANE_HALF_WIDTH_M = 2.0  # m, half a typical 3.5–4 m lane, for lanes without `width`
HALF_WIDTH_RANGE_M = (1.0, 2.5)  # m, a lane half-width outside this is a far boundary
DRIVABLE_TOLERANCE_M = 0.1  # m, centrelines are simplified to this before buffering


def load_scenarionet_scenes(
    path: str | Path | None,
    fit: FitConfig | dict | None = None,
    lane_half_width: float = DEFAULT_LANE_HALF_WIDTH_M,
) -> list[Scene]:
    """Scenes of every ScenarioNet pickle under ``path`` (see the module docstring).

    Args:
        path: a scene pickle or a folder of them.
        fit: Bézier fit settings (None: defaults; a dict of :class:`FitConfig` fields).
        lane_half_width: m, drivable half-width of a lane centreline without ``width`` data.
    """
    config = fit_config(fit)
    try:
        half_width = float(lane_half_width)
    except (TypeError, ValueError) as err:
        raise RacbfError(f"lane_half_width: expected a number, got {lane_half_width!r}") from err
    if not half_width > 0:
        raise RacbfError(f"lane_half_width: must be positive (got {lane_half_width!r})")
    return load_each(
        path,
        find_scenarionet(path),
        lambda file: [read_scene(file, config, half_width)],
        "scene pickle(s)",
    )


def list_scenarionet_recordings(path: str | Path | None) -> list[str]:
    """The recordings of ``path`` (:func:`racbf.data.loader.recordings`): one per scene
    pickle, in :func:`find_scenarionet` order."""
    return [str(file) for file in find_scenarionet(path)]


def find_scenarionet(path: str | Path | None) -> list[Path]:
    """The scene pickles of ``path``, sorted (see the module docstring)."""
    if path is None:
        raise RacbfError("the scenarionet source needs --path (a scene pickle or a folder)")
    path = input_path(path)
    if path.is_file():
        return _from_summary(path.parent) if path.name == SUMMARY_FILE else [path]
    if (path / SUMMARY_FILE).is_file():
        return _from_summary(path)
    files = [
        p for p in path.rglob("*.pkl") if p.name not in (SUMMARY_FILE, MAPPING_FILE) and p.is_file()
    ]
    if not files:
        raise RacbfError(f"{path}: no ScenarioNet scene pickles (*.pkl)")
    return sorted(files)


def _from_summary(folder: Path) -> list[Path]:
    """Scene files listed by ``folder/dataset_summary.pkl``, placed by ``dataset_mapping.pkl``."""
    summary_file = folder / SUMMARY_FILE
    summary = load_pickle(summary_file)
    if not isinstance(summary, dict | list | tuple) or not all(isinstance(k, str) for k in summary):
        raise RacbfError(f"{summary_file}: expected a dict keyed by scene file name")
    mapping_file = folder / MAPPING_FILE
    mapping = load_pickle(mapping_file) if mapping_file.is_file() else {}
    if not isinstance(mapping, dict) or not all(isinstance(v, str) for v in mapping.values()):
        raise RacbfError(f"{mapping_file}: expected a dict of file name -> sub-folder")
    files = []
    for name in summary:
        file = folder / _inside(folder, mapping.get(name, ""), name)
        if not file.is_file():
            raise RacbfError(f"{summary_file}: lists {name!r}, but {file} does not exist")
        files.append(file)
    if not files:
        raise RacbfError(f"{summary_file}: lists no scenes")
    return sorted(set(files))


def _inside(folder: Path, sub: str, name: str) -> Path:
    """The scene file ``sub/name`` relative to ``folder`` (module docstring): ``name`` a bare
    ``*.pkl`` file name (else an error naming the summary), ``sub`` a relative folder (else an
    error naming the mapping)."""
    bare = Path(name)
    if bare.name != name or name in (".", "..") or "\\" in name or not name.endswith(".pkl"):
        raise RacbfError(
            f"{folder / SUMMARY_FILE}: key {name[:120]!r} is not a scene file name (a bare "
            "*.pkl name, no folder)"
        )
    if Path(sub).is_absolute():
        raise RacbfError(
            f"{folder / MAPPING_FILE}: scene {name!r} maps to the absolute folder {sub[:120]!r};"
            " folders are relative to the dataset folder"
        )
    return Path(os.path.normpath(Path(sub) / name))


def read_scene(file: Path, fit: FitConfig, half_width: float) -> Scene:
    """One ScenarioNet pickle -> Scene (tracks fitted, map read)."""
    raw = load_pickle(file, DESCRIPTION_GLOBALS)
    if not isinstance(raw, dict) or not isinstance(raw.get("tracks"), dict):
        what = type(raw).__name__ if not isinstance(raw, dict) else "a dict without 'tracks'"
        raise RacbfError(f"{file}: not a ScenarioNet scene (a dict with 'tracks'); found {what}")
    metadata = raw.get("metadata") or {}
    if not isinstance(metadata, dict):
        raise RacbfError(f"{file}: 'metadata' is a {type(metadata).__name__}, not a dict")
    scene_id = str(metadata.get("scenario_id", raw.get("id", file.stem)))
    grid = _time_base(file, metadata["ts"] if "ts" in metadata else raw.get("ts"))
    ego_id = _ego_id(file, metadata.get("sdc_id", raw.get("sdc_track_index")), raw["tracks"])
    tracks = read_tracks(file, raw["tracks"], grid.num_stamps)
    dataset = dataset_label(file, metadata)
    if not any(t == "vehicle" for t in tracks.types):
        raise RacbfError(f"{file}: no vehicles (no VEHICLE track is valid at any step)")
    if ego_id not in tracks.ids:
        raise RacbfError(f"{file}: the ego track {ego_id!r} is a static object or never valid")
    stamped = np.concatenate([tracks.positions, tracks.yaw[..., None]], axis=-1)
    on_grid, valid = grid.resample(stamped, tracks.valid, angles=(2,))
    positions, yaw = on_grid[..., :2], on_grid[..., 2]
    if dataset == NUSCENES:
        e = tracks.ids.index(ego_id)
        ahead = EGO_REAR_AXLE_TO_CENTER_M * np.stack([np.cos(yaw[e]), np.sin(yaw[e])], -1)
        positions[e] += np.where(valid[e, :, None], ahead, 0.0)  # rear axle -> box centre
    features = raw.get("map_features")
    scene = scene_from_tracks(
        scene_id,
        grid.dt,
        positions,
        yaw,
        valid,
        tracks.ids,
        tracks.types,
        tracks.extents,
        read_map(file, features, half_width) if features else None,
        fit,
        ego_id,
        source=str(file),
    )
    return replace(scene, dataset=dataset)


def dataset_label(file: Path, metadata: dict) -> str:
    """``scenarionet/<dataset>`` of a scene file (module docstring)."""
    name = metadata.get("dataset")
    if not isinstance(name, str) or not name.strip():
        match = re.fullmatch(r"sd_([A-Za-z0-9]+)_.+", file.stem)
        name = match.group(1) if match else ""
    name = name.strip().lower()
    return f"scenarionet/{name}" if name else "scenarionet"


def _time_base(file: Path, ts: Any) -> TimeGrid:
    """The uniform grid of the file's time stamps (:func:`~racbf.data.resample.time_grid`)."""
    if ts is None:
        raise RacbfError(f"{file}: no time stamps ('metadata.ts' or 'ts')")
    try:
        stamps = np.asarray(ts, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise RacbfError(f"{file}: 'ts' is not a list of numbers") from err
    if stamps.size == 0:
        raise RacbfError(f"{file}: no time steps ('ts' is empty)")
    check_finite(str(file), stamps, "ts")
    return time_grid(str(file), stamps, "ts")


def _ego_id(file: Path, sdc: Any, tracks: dict) -> str:
    if sdc is None:
        raise RacbfError(f"{file}: no ego ('metadata.sdc_id' or 'sdc_track_index')")
    if str(sdc) not in {str(k) for k in tracks}:
        raise RacbfError(f"{file}: the ego {sdc!r} (sdc id) is not one of the tracks")
    return str(sdc)


@dataclass(frozen=True)
class Tracks:
    """The agents of a file that are valid at some step, on the file's T steps.

    Attributes:
        ids: ``A`` track ids (strings). types: ``A`` Scene agent types.
        positions: ``[A, T, 2]`` box centres, m. yaw: ``[A, T]`` headings, rad.
        valid: ``[A, T]`` bool. extents: ``[A, 2]`` (length, width), m.
    """

    ids: list[str]
    types: list[str]
    positions: np.ndarray
    yaw: np.ndarray
    valid: np.ndarray
    extents: np.ndarray


def read_tracks(file: Path, tracks: dict, num_steps: int) -> Tracks:
    """Agents of ``tracks`` (static objects skipped), checked for finite values and for
    headings that agree with the velocities."""
    ids, types, rows, seen = [], [], [], set()
    for key, track in tracks.items():
        tid = str(key)
        if not isinstance(track, dict) or not isinstance(track.get("state"), dict):
            raise RacbfError(f"{file}: track {tid}: not a dict with a 'state' dict")
        kind = track.get("type")
        if not isinstance(kind, str):
            raise RacbfError(f"{file}: track {tid}: 'type' is not a string ({kind!r})")
        if kind in STATIC_TYPES:
            continue
        if tid in seen:
            raise RacbfError(f"{file}: track id {tid!r} appears twice")
        seen.add(tid)
        ids.append(tid)
        types.append(AGENT_TYPES.get(kind, "other"))
        rows.append(_state(file, tid, track["state"], num_steps))
    if not ids:
        raise RacbfError(f"{file}: no vehicles (no VEHICLE track)")
    positions, yaw, velocity, valid, size = (np.stack(column) for column in zip(*rows, strict=True))
    for name, values in (("position", positions), ("heading", yaw), ("velocity", velocity)):
        _check_finite(file, ids, name, values, valid)
    check_heading_matches_motion(str(file), yaw, velocity, valid)
    extents = _extents(size, valid, types)
    keep = valid.any(axis=1)
    flat = keep & ~(extents > 0).all(axis=1)
    if flat.any():
        a = int(np.argmax(flat))
        raise RacbfError(
            f"{file}: track {ids[a]}: length and width must be positive (medians over its "
            f"valid steps: {extents[a, 0]:g} x {extents[a, 1]:g} m)"
        )
    k = np.flatnonzero(keep)
    return Tracks(
        [ids[i] for i in k],
        [types[i] for i in k],
        positions[keep],
        yaw[keep],
        valid[keep],
        extents[keep],
    )


def _state(file: Path, tid: str, state: dict, num_steps: int) -> tuple[np.ndarray, ...]:
    """(position [T, 2], heading [T], velocity [T, 2], valid [T], size [T, 2]) of a track,
    zero where not valid."""
    valid = _field(file, tid, state, "valid", num_steps, 1)[:, 0] > 0.5
    position = _field(file, tid, state, "position", num_steps, 2)
    heading = _field(file, tid, state, "heading", num_steps, 1)[:, 0]
    velocity = _field(file, tid, state, "velocity", num_steps, 2)
    if "length" in state and "width" in state:
        length = _field(file, tid, state, "length", num_steps, 1)
        width = _field(file, tid, state, "width", num_steps, 1)
        size = np.concatenate([length, width], axis=1)
    elif "size" in state:
        size = _field(file, tid, state, "size", num_steps, 2)
    else:
        raise RacbfError(f"{file}: track {tid}: state has neither 'length'/'width' nor 'size'")
    mask = valid[:, None]
    return (
        np.where(mask, position, 0.0),
        np.where(valid, heading, 0.0),
        np.where(mask, velocity, 0.0),
        valid,
        np.where(mask, size, 0.0),
    )


def _field(
    file: Path, tid: str, state: dict, name: str, num_steps: int, columns: int
) -> np.ndarray:
    """``state[name]`` as float64 ``[T, columns]`` (first columns of (T,), (T, 1), (T, C))."""
    if name not in state:
        raise RacbfError(f"{file}: track {tid}: state has no {name!r}")
    try:
        values = np.asarray(state[name], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise RacbfError(f"{file}: track {tid}: state {name!r} is not numeric") from err
    values = values.reshape(values.shape[0], -1) if values.ndim in (1, 2) else values
    if values.ndim != 2 or values.shape[0] != num_steps or values.shape[1] < columns:
        raise RacbfError(
            f"{file}: track {tid}: state {name!r} has shape {np.shape(state[name])}, expected "
            f"({num_steps},{' 1' if columns == 1 else f' {columns}'}) (one row per time step)"
        )
    return values[:, :columns]


def _check_finite(file: Path, ids: list[str], name: str, values: np.ndarray, valid) -> None:
    """Every valid sample of ``values [A, T, ...]`` must be finite (rows are time steps)."""
    finite = np.isfinite(values.reshape(*valid.shape, -1)).all(axis=-1) | ~valid
    if finite.all():
        return
    a = int(np.argmax(~finite.all(axis=1)))
    flat = values.reshape(*valid.shape, -1)[a]
    column = int(np.argmax(~np.isfinite(flat).all(axis=0)))
    rows = np.flatnonzero(valid[a])
    check_finite(str(file), flat[rows, column], f"track {ids[a]} {name}", rows)


def _extents(size: np.ndarray, valid: np.ndarray, types: list[str]) -> np.ndarray:
    """``[A, 2]`` (length, width): the median of ``size [A, T, 2]`` over valid steps."""
    masked = np.where(valid[..., None], size, np.nan)
    extents = np.zeros((size.shape[0], 2))
    seen = valid.any(axis=1)
    extents[seen] = np.nanmedian(masked[seen], axis=1)
    long = np.isin(types, LONG_TYPES)
    extents[long] = np.sort(extents[long], axis=1)[:, ::-1]
    return extents


def read_map(file: Path, features: Any, half_width: float) -> SceneMap | None:
    """Lanes, drivable areas and crossings of ``map_features`` (see the module docstring)."""
    if not isinstance(features, Mapping):
        raise RacbfError(f"{file}: 'map_features' is a {type(features).__name__}, not a dict")
    lanes, polygons, crossings, buffered, radii = [], [], [], [], []
    for key, feature in features.items():
        kind = feature.get("type") if isinstance(feature, dict) else None
        if not isinstance(kind, str):
            continue  # e.g. the self-referencing dicts of the "old format" files
        if kind.startswith("LANE_") or kind == "UNKNOWN":
            centre = _points(file, key, feature, "polyline")
            if centre is None or len(centre) < 2:
                continue
            lanes.append(Lane(centre, None, None, str(key)))
            area = _points(file, key, feature, "polygon")
            if area is not None and len(area) >= 3:
                polygons.append(area)
            else:
                buffered.append(centre)
                radii.append(_half_width(feature.get("width"), half_width))
        elif kind in CROSSING_TYPES:
            outline = _points(file, key, feature, "polygon")
            outline = outline if outline is not None else _points(file, key, feature, "polyline")
            if outline is not None and len(outline) >= 3:
                crossings.append(outline)
    if not (lanes or crossings):
        return None
    return SceneMap(polygons + _buffer(buffered, radii), lanes, crossings)


def _points(file: Path, key: Any, feature: dict, name: str) -> np.ndarray | None:
    """``feature[name]`` as float64 (x, y) points ``[N, 2]``, None when absent."""
    if name not in feature or feature[name] is None:
        return None
    try:
        points = np.asarray(feature[name], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise RacbfError(f"{file}: map feature {key}: {name!r} is not a list of points") from err
    if points.size == 0:
        return None
    if points.ndim != 2 or points.shape[1] < 2:
        raise RacbfError(
            f"{file}: map feature {key}: {name!r} has shape {points.shape}, expected (N, 2 or 3)"
        )
    if not np.isfinite(points[:, :2]).all():
        raise RacbfError(f"{file}: map feature {key}: {name!r} has non-finite coordinates")
    return points[:, :2]


def _half_width(width: Any, default: float) -> float:
    """A lane's drivable half-width, m, from MetaDrive's per-point boundary distances
    ``width [N, 2]`` (the nearer positive side, median over the lane; clipped)."""
    if width is None:
        return default
    try:
        sides = np.asarray(width, dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError):
        return default
    nearer = np.where(np.isfinite(sides) & (sides > 0), sides, np.inf).min(axis=1)
    nearer = nearer[np.isfinite(nearer)]
    if nearer.size == 0:
        return default
    return float(np.clip(np.median(nearer), *HALF_WIDTH_RANGE_M))


def _buffer(lines: list[np.ndarray], radii: list[float]) -> list[np.ndarray]:
    """Outlines ``[P, 2]`` of the centrelines ``lines`` buffered by ``radii`` (vectorised)."""
    if not lines:
        return []
    index = np.repeat(np.arange(len(lines)), [len(line) for line in lines])
    strings = shapely.linestrings(np.concatenate(lines), indices=index)
    # simplifying the centrelines first keeps the outlines small (Waymo samples every 0.5 m)
    strings = shapely.simplify(strings, DRIVABLE_TOLERANCE_M, preserve_topology=False)
    areas = shapely.buffer(strings, np.asarray(radii), quad_segs=2)
    rings = shapely.get_exterior_ring(areas)
    coords, owner = shapely.get_coordinates(rings, return_index=True)
    cuts = np.flatnonzero(np.diff(owner)) + 1
    return [c for c in np.split(coords, cuts) if len(c) >= 3]
