"""``nuscenes`` source: nuScenes (the paper's data) from its published JSON tables.

Options: ``version`` (default ``v1.0-mini``), ``dataroot`` (default: the path), ``subset``: a
location (``log.location``), default ``boston-seaport`` as in the paper (Sec. V); ``None`` or
``"all"`` keeps every location. The tables (``<dataroot>/<version>/*.json``) are read by
:mod:`racbf.data.sources.nuscenes_db`, no devkit needed. The map comes from the map expansion
(``<dataroot>/maps/expansion/<location>.json``, :mod:`racbf.data.sources.nuscenes_map`) when it
is present: drivable areas (outer rings; holes are not kept), pedestrian crossings, and lane /
lane-connector centrelines (``arcline_path_3`` discretised at 0.5 m,
:mod:`racbf.data.sources.nuscenes_arcline`). Without it scenes have no map.

Time base: annotations exist only at the 2 Hz keyframes. Positions and (unwrapped) yaw are
interpolated linearly to the 10 Hz grid (``hz``) between consecutive annotated keyframes of an
instance, and the Bézier fit (:mod:`racbf.data.fitting`, 2 s window) runs on that grid, as for
every other source. A skipped keyframe is a gap. A scene's grid is bounded like every
source's (:func:`racbf.data.resample.check_scene_size`), checked before it is allocated. The recording car is agent ``"ego"`` from the
ego poses of the ``LIDAR_TOP`` sample_data chain (20 Hz sweeps when present, else keyframes);
its frame's origin is the rear axle (nuScenes convention), so the box centre is put
:data:`EGO_REAR_AXLE_TO_CENTER_M` ahead, with the Renault Zoe box :data:`EGO_EXTENT`.

Categories: ``vehicle.*`` are vehicles (``vehicle.trailer`` is "other", ``vehicle.bicycle``
and ``vehicle.motorcycle`` cyclists), ``human.pedestrian.*`` pedestrians, ``animal`` other;
``movable_object.*`` and ``static_object.*`` are skipped unless ``include_static``. Rows in
error messages count records of the JSON table from 1. ``hz`` is at most :data:`MAX_HZ`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from racbf.data.fitting import FitConfig
from racbf.data.resample import check_scene_size
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.data.sources import fit_config, scene_from_tracks
from racbf.data.sources.nuscenes_db import NuScenesTables
from racbf.errors import RacbfError

if TYPE_CHECKING:  # shapely (the map reader's) is needed only when a map expansion is present
    from racbf.data.sources.nuscenes_map import NuScenesMapExpansion


EGO_EXTENT = (4.084, 1.730)  # m, Renault Zoe
EGO_REAR_AXLE_TO_CENTER_M = 1.3  # approximate (2.59 m wheelbase)
MAP_MARGIN_M = 60.0  # map records kept around the scene's agents
STATIC_PREFIXES = ("movable_object.", "static_object.")
MAX_HZ = 1000.0  # the grid rate ``hz`` at most this
LANE_RESOLUTION_M = 0.5


def load_nuscenes_scenes(
    path: str | Path | None,
    version: str = "v1.0-mini",
    dataroot: str | Path | None = None,
    subset: str | None = "boston-seaport",
    hz: float = 10.0,
    include_static: bool = False,
    ego_extent: tuple[float, float] = EGO_EXTENT,
    fit: FitConfig | dict | None = None,
) -> list[Scene]:
    """Scenes of a nuScenes database (see the module docstring)."""
    if isinstance(hz, bool) or not (isinstance(hz, int | float) and 0 < hz <= MAX_HZ):
        raise RacbfError(f"hz: must be a rate in (0, {MAX_HZ:.0f}] Hz, got {hz!r}")
    root = Path(dataroot if dataroot is not None else path or "")
    if not str(root) or not root.is_dir():
        raise RacbfError(f"{root}: not a directory (give the nuScenes dataroot as --path)")
    nusc = check_tables(root / version)
    try:
        nusc.make_reverse_index()
        return _scenes(nusc, subset, 1.0 / hz, include_static, tuple(ego_extent), fit_config(fit))
    except (KeyError, TypeError, IndexError) as err:
        raise RacbfError(
            f"{root / version}: inconsistent nuScenes tables ({type(err).__name__}: {err})"
        ) from err


def _scenes(nusc: NuScenesTables, subset, dt, include_static, ego_extent, fit) -> list[Scene]:
    subset = None if subset in (None, "", "all") else subset
    scenes = nusc.tables["scene"]
    chosen = [s for s in scenes if subset is None or _location(nusc, s) == subset]
    if not chosen:
        found = sorted({_location(nusc, s) for s in scenes})
        raise RacbfError(f"{nusc.table_root}: no scenes in subset {subset!r} (locations: {found})")
    maps: dict[str, object] = {}
    return [_scene(nusc, s, dt, include_static, ego_extent, maps, fit) for s in chosen]


def _location(nusc: NuScenesTables, scene: dict) -> str:
    return nusc.get("log", scene["log_token"])["location"]


def check_tables(table_root: Path) -> NuScenesTables:
    """The tables of ``table_root``: each of :data:`TABLES` exists and is a JSON list of
    records; poses, boxes and times are numbers; no instance is annotated twice in a sample."""
    nusc = NuScenesTables(table_root)
    tables = nusc.tables
    annotations = table_root / "sample_annotation.json"
    for field, size, positive in (
        ("translation", 3, False),
        ("size", 3, True),
        ("rotation", 4, False),
    ):
        _check_vectors(annotations, tables["sample_annotation"], field, size, positive)
    for field, size in (("translation", 3), ("rotation", 4)):
        _check_vectors(table_root / "ego_pose.json", tables["ego_pose"], field, size, False)
    for name in ("sample", "ego_pose", "sample_data"):
        _check_vectors(table_root / f"{name}.json", tables[name], "timestamp", None, False)
    seen = set()
    for row, record in enumerate(tables["sample_annotation"], start=1):
        key = (record.get("instance_token"), record.get("sample_token"))
        if key in seen:
            raise RacbfError(
                f"{annotations}: row {row}: duplicate frame (instance {key[0]} "
                f"annotated twice in sample {key[1]})"
            )
        seen.add(key)
    return nusc


def _check_vectors(
    file: Path, table: list[dict], field: str, size: int | None, positive: bool
) -> None:
    """Each record's ``field`` is ``size`` finite numbers (a number when size is None)."""
    for row, record in enumerate(table, start=1):
        value = record.get(field)
        items = [value] if size is None else value
        if not (
            isinstance(items, list)
            and len(items) == (size or 1)
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in items)
        ):
            raise RacbfError(f"{file}: row {row}, field {field!r}: expected {size or 1} number(s)")
        if not np.all(np.isfinite(items)):
            raise RacbfError(f"{file}: row {row}, field {field!r}: not finite")
        if positive and not np.all(np.asarray(items) > 0):
            raise RacbfError(f"{file}: row {row}, field {field!r}: must be positive")
        if field == "rotation" and np.linalg.norm(items) < 1e-6:
            raise RacbfError(f"{file}: row {row}, field 'rotation': zero quaternion")


def quaternion_yaw(q_wxyz: np.ndarray) -> np.ndarray:
    """Heading of scalar-first quaternions ``[..., 4]``."""
    w, x, y, z = np.moveaxis(np.asarray(q_wxyz, dtype=np.float64), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def resample(
    times: np.ndarray, xy: np.ndarray, yaw: np.ndarray, grid: np.ndarray, max_gap: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation of observations (``times [n]`` sorted, ``xy [n, 2]``, ``yaw [n]``)
    onto ``grid [M]`` -> (xy ``[M, 2]``, yaw ``[M]``, valid ``[M]``).

    Grid points between two observations at most ``max_gap`` apart are valid; an isolated
    observation fills its nearest grid point.
    """
    yaw = np.unwrap(yaw)
    n, step = len(times), grid[1] - grid[0] if len(grid) > 1 else 1.0
    left = np.clip(np.searchsorted(times, grid, side="right") - 1, 0, max(n - 2, 0))
    right = np.minimum(left + 1, n - 1)
    span = times[right] - times[left]
    inside = (grid >= times[left] - 1e-9) & (grid <= times[right] + 1e-9) & (span <= max_gap)
    w = np.where(span > 0, (grid - times[left]) / np.where(span > 0, span, 1.0), 0.0)
    out_xy = xy[left] * (1 - w[:, None]) + xy[right] * w[:, None]
    out_yaw = yaw[left] * (1 - w) + yaw[right] * w
    valid = inside & (n > 1)
    nearest = np.clip(np.round((times - grid[0]) / step).astype(int), 0, len(grid) - 1)
    lone = ~valid[nearest] & (np.abs(grid[nearest] - times) <= step / 2)
    out_xy[nearest[lone]], out_yaw[nearest[lone]] = xy[lone], yaw[lone]
    valid[nearest[lone]] = True
    return out_xy, out_yaw, valid


def _scene(
    nusc: NuScenesTables, scene: dict, dt: float, include_static: bool, ego_extent, maps, fit
) -> Scene:
    """One nuScenes scene -> Scene on the ``dt`` grid, the ego last."""
    samples = _samples(nusc, scene)
    start = samples[0]["timestamp"]
    tau = np.array([(s["timestamp"] - start) / 1e6 for s in samples])
    num_steps = int(np.floor(tau[-1] / dt + 1e-6)) + 1
    tracks = _annotations(nusc, samples, include_static)
    where = f"{Path(nusc.table_root) / 'sample.json'}: scene {scene.get('name', scene['token'])}"
    check_scene_size(where, len(tracks) + 1, num_steps)  # + 1: the ego
    grid = np.arange(num_steps) * dt
    max_gap = 1.5 * float(np.median(np.diff(tau))) if len(tau) > 1 else dt
    ids, types, extents, xy, yaw, valid = [], [], [], [], [], []
    for instance, (kind, obs) in tracks.items():
        k = np.array([o[0] for o in obs])
        arr = np.array([o[1:] for o in obs])  # x, y, yaw, length, width
        a_xy, a_yaw, a_valid = resample(tau[k], arr[:, :2], arr[:, 2], grid, max_gap)
        ids.append(instance)
        types.append(kind)
        extents.append(np.median(arr[:, 3:5], axis=0))
        xy.append(a_xy)
        yaw.append(a_yaw)
        valid.append(a_valid)
    e_times, e_xy, e_yaw = _ego_poses(nusc, samples, start)
    e_xy = e_xy + EGO_REAR_AXLE_TO_CENTER_M * np.stack([np.cos(e_yaw), np.sin(e_yaw)], -1)
    a_xy, a_yaw, a_valid = resample(e_times, e_xy, e_yaw, grid, max_gap)
    ids.append("ego")
    types.append("vehicle")
    extents.append(ego_extent)
    xy.append(a_xy)
    yaw.append(a_yaw)
    valid.append(a_valid)
    log = nusc.get("log", scene["log_token"])
    scene_map = _scene_map(
        nusc.dataroot,
        log["location"],
        np.concatenate([p[v] for p, v in zip(xy, valid, strict=True)]),
        maps,
    )
    return scene_from_tracks(
        scene["name"],
        dt,
        np.stack(xy),
        np.stack(yaw),
        np.stack(valid),
        ids,
        types,
        np.array(extents),
        scene_map,
        fit,
        source=f"{nusc.dataroot} (scene {scene['name']})",
    )


def _samples(nusc: NuScenesTables, scene: dict) -> list[dict]:
    """The scene's keyframes in order; time must increase along the chain."""
    out: list[dict] = []
    token = scene["first_sample_token"]
    while token:
        sample = nusc.get("sample", token)
        if out and sample["timestamp"] <= out[-1]["timestamp"]:
            raise RacbfError(
                f"{nusc.table_root / 'sample.json'}: sample {token}: time goes backwards"
            )
        out.append(sample)
        token = sample["next"]
    return out


def _annotations(nusc: NuScenesTables, samples: Sequence[dict], include_static: bool) -> dict:
    """instance -> (type, [(keyframe, x, y, yaw, length, width), ...])."""
    tracks: dict[str, tuple[str, list]] = {}
    for k, sample in enumerate(samples):
        for token in sample["anns"]:
            ann = nusc.get("sample_annotation", token)
            kind = category_type(ann["category_name"])
            if kind is None and not include_static:
                continue
            x, y = ann["translation"][:2]
            width, length = ann["size"][:2]  # nuScenes sizes are (width, length, height)
            row = (k, x, y, float(quaternion_yaw(ann["rotation"])), length, width)
            tracks.setdefault(ann["instance_token"], (kind or "other", []))[1].append(row)
    return tracks


def category_type(name: str) -> str | None:
    """Scene type of a nuScenes category (None: a static object)."""
    if name.startswith(STATIC_PREFIXES):
        return None
    if name in ("vehicle.bicycle", "vehicle.motorcycle"):
        return "cyclist"
    if name.startswith("vehicle.") and name != "vehicle.trailer":
        return "vehicle"
    return "pedestrian" if name.startswith("human.pedestrian") else "other"


def _ego_poses(nusc: NuScenesTables, samples: Sequence[dict], start: int):
    """Ego (times [n] s, rear-axle xy [n, 2], yaw [n]) along the LIDAR_TOP sample_data chain."""
    token = samples[0]["data"].get("LIDAR_TOP")
    if token is None:
        raise RacbfError(f"{nusc.table_root}: sample {samples[0]['token']} has no LIDAR_TOP data")
    end, poses, seen = samples[-1]["timestamp"], [], set()
    while token:
        if token in seen:
            raise RacbfError(
                f"{nusc.table_root / 'sample_data.json'}: sample_data {token}: the chain loops"
            )
        seen.add(token)
        record = nusc.get("sample_data", token)
        if record["timestamp"] > end:
            break
        poses.append(nusc.get("ego_pose", record["ego_pose_token"]))
        token = record["next"]
    times = np.array([(p["timestamp"] - start) / 1e6 for p in poses])
    order = np.argsort(times, kind="stable")
    xy = np.array([p["translation"][:2] for p in poses])[order]
    yaw = quaternion_yaw(np.array([p["rotation"] for p in poses]))[order]
    return times[order], xy, yaw


def _scene_map(dataroot: Path, location: str, points: np.ndarray, maps: dict) -> SceneMap | None:
    """The map-expansion records around ``points [N, 2]`` (None without the expansion)."""
    file = Path(dataroot) / "maps" / "expansion" / f"{location}.json"
    if Path(location).name != location or not file.is_file():
        return None
    if location not in maps:
        from racbf.data.sources.nuscenes_map import NuScenesMapExpansion

        maps[location] = NuScenesMapExpansion(file)
    return map_patch(maps[location], points.min(0) - MAP_MARGIN_M, points.max(0) + MAP_MARGIN_M)


def map_patch(nmap: NuScenesMapExpansion, low: np.ndarray, high: np.ndarray) -> SceneMap:
    """Drivable areas, crossings and lane centrelines of ``nmap`` in the box [low, high]."""
    box = (float(low[0]), float(low[1]), float(high[0]), float(high[1]))
    found = nmap.records_in_patch(box)
    areas = [
        nmap.ring(p)
        for t in found["drivable_area"]
        for p in nmap.polygon_tokens("drivable_area", t)
    ]
    crossings = [
        nmap.ring(p) for t in found["ped_crossing"] for p in nmap.polygon_tokens("ped_crossing", t)
    ]
    centres = nmap.lane_centrelines(found["lane"] + found["lane_connector"], LANE_RESOLUTION_M)
    lanes = [Lane(p[:, :2], lane_id=t) for t, p in centres.items() if len(p) >= 2]
    return SceneMap(areas, lanes, crossings)
