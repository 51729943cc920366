"""The prepared dataset on disk (written by ``racbf data prepare``), format version 1.

Layout of a prepared directory ``D``::

    D/summary.json         {"format": "racbf-prepared", "version": 1, "source", "path",
                            "options", "pairs_options", "scenes", "agents", "vehicles",
                            "pairs", "seconds", "files": [{"file", "scene_id", "agents",
                            "steps", "pairs"}, ...]}
    D/scenes/00000.npz     one scene per file, numpy .npz (no pickles), arrays:
        scene_id ()  str      dt ()  float64      timestamps [T]  float64
        agent_ids [A] str     agent_types [A] str  extents [A, 2]  float64
        states [A, T, 4]      inputs [A, T, 2]     valid [A, T]  bool
        pairs [P, 3] int64    (i, j, t) from :func:`racbf.data.pairs`
        has_map () bool, and each map polyline set as  <name>_xy [N, 2] + <name>_offsets [K + 1]
        (polyline k is xy[offsets[k]:offsets[k + 1]]) for name in map_drivable, map_crossings,
        map_lane_center, map_lane_left, map_lane_right (an empty left/right polyline: unknown
        boundary), plus map_lane_ids [L] str.

``seconds`` is the summed span ``(T − 1)·dt`` of the scenes. The directory is written next to
its final place under a temporary name and renamed at the end, so a failed run leaves no
partial ``D``.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable, Sequence
from itertools import pairwise
from pathlib import Path

import numpy as np

from racbf.atomic import output_dir
from racbf.data.pairs import pairs as find_pairs
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.errors import RacbfError

FORMAT, VERSION = "racbf-prepared", 1
SCENE_ARRAYS = (
    "scene_id",
    "dt",
    "timestamps",
    "agent_ids",
    "agent_types",
    "extents",
    "states",
    "inputs",
    "valid",
    "pairs",
    "has_map",
)
POLYLINE_SETS = (
    "map_drivable",
    "map_crossings",
    "map_lane_center",
    "map_lane_left",
    "map_lane_right",
)


def save_prepared(
    scenes: Sequence[Scene],
    out_dir: str | Path,
    *,
    source: str = "",
    path: str | None = None,
    options: dict | None = None,
    pairs_options: dict | None = None,
    overwrite: bool = False,
    on_scene: Callable[[Scene], None] | None = None,
) -> dict:
    """Write ``scenes`` and their pairs to ``out_dir`` atomically; returns the summary.

    Args:
        pairs_options: keyword arguments of :func:`racbf.data.pairs` (θ_max, radius, ...).
        overwrite: replace an existing ``out_dir`` (else it is an error).
        on_scene: called after each scene is written (progress bars).
    """
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise RacbfError(f"{out}: already exists (choose another --out or overwrite it)")
    with output_dir(out) as tmp:
        (tmp / "scenes").mkdir()
        files = []
        for k, scene in enumerate(scenes):
            scene_pairs = find_pairs(scene, **(pairs_options or {}))
            name = f"scenes/{k:05d}.npz"
            np.savez(tmp / name, **scene_arrays(scene, scene_pairs))
            files.append(
                {
                    "file": name,
                    "scene_id": scene.scene_id,
                    "agents": scene.num_agents,
                    "steps": scene.num_steps,
                    "pairs": len(scene_pairs),
                }
            )
            if on_scene is not None:
                on_scene(scene)
        summary = _summary(scenes, files, source, path, options, pairs_options)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _summary(scenes, files, source, path, options, pairs_options) -> dict:
    return {
        "format": FORMAT,
        "version": VERSION,
        "source": source,
        "path": None if path is None else str(path),
        "options": {k: _jsonable(v) for k, v in (options or {}).items()},
        "pairs_options": dict(pairs_options or {}),
        "scenes": len(files),
        "agents": int(sum(s.num_agents for s in scenes)),
        "vehicles": int(sum(t == "vehicle" for s in scenes for t in s.agent_types)),
        "pairs": int(sum(f["pairs"] for f in files)),
        "seconds": float(sum(max(s.num_steps - 1, 0) * s.dt for s in scenes)),
        "files": files,
    }


def _jsonable(value):
    """Options as JSON (dataclass configs and paths become their repr/str)."""
    if isinstance(value, str | int | float | bool | type(None)):
        return value
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return repr(value) if not isinstance(value, Path) else str(value)


def scene_arrays(scene: Scene, scene_pairs: np.ndarray) -> dict[str, np.ndarray]:
    """The npz arrays of one scene (see the module docstring)."""
    arrays = {
        "scene_id": np.array(scene.scene_id),
        "dt": np.array(float(scene.dt)),
        "timestamps": np.asarray(scene.timestamps, dtype=np.float64),
        "agent_ids": np.array(scene.agent_ids, dtype=str).reshape(-1),
        "agent_types": np.array(scene.agent_types, dtype=str).reshape(-1),
        "extents": np.asarray(scene.extents, dtype=np.float64),
        "states": np.asarray(scene.states, dtype=np.float64),
        "inputs": np.asarray(scene.inputs, dtype=np.float64),
        "valid": np.asarray(scene.valid, dtype=bool),
        "pairs": np.asarray(scene_pairs, dtype=np.int64).reshape(-1, 3),
        "has_map": np.array(scene.map is not None),
    }
    m = scene.map or SceneMap()
    lanes = m.lanes
    sets = {
        "map_drivable": m.drivable_areas,
        "map_crossings": m.crossings,
        "map_lane_center": [lane.centerline for lane in lanes],
        "map_lane_left": [lane.left_boundary for lane in lanes],
        "map_lane_right": [lane.right_boundary for lane in lanes],
    }
    for name, lines in sets.items():
        arrays[f"{name}_xy"], arrays[f"{name}_offsets"] = pack_polylines(lines)
    arrays["map_lane_ids"] = np.array([lane.lane_id for lane in lanes], dtype=str).reshape(-1)
    return arrays


def pack_polylines(lines: Sequence[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
    """Polylines (None: empty) -> (points ``[N, 2]``, offsets ``[K + 1]``)."""
    parts = [
        np.zeros((0, 2)) if p is None else np.asarray(p, dtype=np.float64)[:, :2] for p in lines
    ]
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
    return (np.concatenate(parts) if parts else np.zeros((0, 2))), offsets


def unpack_polylines(xy: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    """Inverse of :func:`pack_polylines` (empty polylines come back as ``[0, 2]`` arrays)."""
    return [xy[a:b] for a, b in pairwise(offsets)]


def read_summary(prepared_dir: str | Path) -> dict:
    """The checked ``summary.json`` of a prepared directory."""
    file = Path(prepared_dir) / "summary.json"
    if not Path(prepared_dir).is_dir():
        raise RacbfError(f"{prepared_dir}: not a directory (run `racbf data prepare`)")
    try:
        summary = json.loads(file.read_text())
    except FileNotFoundError as err:
        raise RacbfError(f"{file}: missing, not a prepared dataset") from err
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RacbfError(f"{file}: not valid JSON ({err})") from err
    if not isinstance(summary, dict) or summary.get("format") != FORMAT:
        raise RacbfError(f"{file}: not a {FORMAT} summary")
    if summary.get("version") != VERSION:
        raise RacbfError(f"{file}: format version {summary.get('version')}, expected {VERSION}")
    files = summary.get("files")
    if not isinstance(files, list) or not all(isinstance(f, dict) and "file" in f for f in files):
        raise RacbfError(f"{file}: 'files' is not a list of scene files")
    return summary


def load_prepared(prepared_dir: str | Path) -> list[Scene]:
    """The scenes of a prepared directory, checked (RacbfError naming the bad file)."""
    return [scene for scene, _ in _load_all(prepared_dir)]


def load_prepared_pairs(prepared_dir: str | Path) -> list[np.ndarray]:
    """The stored ``[P, 3]`` (i, j, t) pairs of each scene, in :func:`load_prepared` order."""
    return [scene_pairs for _, scene_pairs in _load_all(prepared_dir)]


def _load_all(prepared_dir: str | Path) -> list[tuple[Scene, np.ndarray]]:
    summary = read_summary(prepared_dir)
    return [load_scene_file(Path(prepared_dir) / f["file"]) for f in summary["files"]]


def load_scene_file(file: Path) -> tuple[Scene, np.ndarray]:
    """One checked scene file -> (scene, pairs ``[P, 3]``)."""
    try:
        with np.load(file, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError as err:
        raise RacbfError(f"{file}: missing scene file") from err
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise RacbfError(f"{file}: corrupt scene file ({' '.join(str(err).split())})") from err
    needed = SCENE_ARRAYS + tuple(f"{n}_{p}" for n in POLYLINE_SETS for p in ("xy", "offsets"))
    missing = [k for k in needed + ("map_lane_ids",) if k not in arrays]
    if missing:
        raise RacbfError(f"{file}: missing array(s) {', '.join(missing)}")
    try:
        scene = Scene(
            scene_id=str(arrays["scene_id"]),
            dt=float(arrays["dt"]),
            timestamps=arrays["timestamps"].astype(np.float64),
            agent_ids=[str(a) for a in arrays["agent_ids"]],
            agent_types=[str(a) for a in arrays["agent_types"]],
            extents=arrays["extents"].astype(np.float64),
            states=arrays["states"].astype(np.float64),
            inputs=arrays["inputs"].astype(np.float64),
            valid=arrays["valid"].astype(bool),
            map=_map_of(arrays) if bool(arrays["has_map"]) else None,
        )
    except (ValueError, TypeError, IndexError) as err:
        raise RacbfError(f"{file}: {err}") from err
    _check_scene(file, scene, arrays["pairs"])
    return scene, arrays["pairs"].astype(np.int64)


def _map_of(arrays: dict[str, np.ndarray]) -> SceneMap:
    sets = {n: unpack_polylines(arrays[f"{n}_xy"], arrays[f"{n}_offsets"]) for n in POLYLINE_SETS}
    lanes = [
        Lane(c, left if len(left) else None, right if len(right) else None, str(i))
        for c, left, right, i in zip(
            sets["map_lane_center"],
            sets["map_lane_left"],
            sets["map_lane_right"],
            arrays["map_lane_ids"],
            strict=True,
        )
    ]
    return SceneMap(sets["map_drivable"], lanes, sets["map_crossings"])


def _check_scene(file: Path, scene: Scene, scene_pairs: np.ndarray) -> None:
    """Values a corrupt file could hold that the Scene constructor does not catch."""
    if not (np.isfinite(scene.dt) and scene.dt > 0):
        raise RacbfError(f"{file}: dt must be a positive number ({scene.dt})")
    for name in ("states", "inputs"):
        if not np.isfinite(getattr(scene, name)).all():
            raise RacbfError(f"{file}: {name} hold NaN or infinite values")
    if not (np.isfinite(scene.extents).all() and (scene.extents > 0).all()):
        raise RacbfError(f"{file}: extents must be positive numbers")
    if scene_pairs.ndim != 2 or scene_pairs.shape[1] != 3:
        raise RacbfError(f"{file}: pairs has shape {scene_pairs.shape}, expected [P, 3]")
    limits = np.array([scene.num_agents, scene.num_agents, scene.num_steps])
    if len(scene_pairs) and ((scene_pairs < 0) | (scene_pairs >= limits)).any():
        raise RacbfError(f"{file}: pairs index agents or steps out of range")
