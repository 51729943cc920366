"""The prepared dataset on disk (written by ``racbf data prepare``), format version 2.

Layout of a prepared directory ``D``::

    D/summary.json         {"format": "racbf-prepared", "version": 2, "source", "path",
                            "options", "pairs_options", "scenes", "agents", "vehicles",
                            "pairs", "seconds", "per_source": {dataset: {"scenes",
                            "agents": {type: count}, "pairs", "seconds"}},
                            "files": [{"file", "scene_id", "agents", "steps", "pairs",
                                       "dataset", "recording"}, ...]}
    D/scenes/00000.npz     one scene per file, numpy .npz (no pickles), arrays:
        scene_id ()  str      ego_id () str       dt ()  float64      timestamps [T]  float64
        agent_ids [A] str     agent_types [A] str  extents [A, 2]  float64
        states [A, T, 4]      inputs [A, T, 2]     valid [A, T]  bool
        pairs [P, 3] int64    (i, j, t) from :func:`racbf.data.pairs`
        has_map () bool, and each map polyline set as  <name>_xy [N, 2] + <name>_offsets [K + 1]
        (polyline k is xy[offsets[k]:offsets[k + 1]]) for name in map_drivable, map_crossings,
        map_lane_center, map_lane_left, map_lane_right (an empty left/right polyline: unknown
        boundary), plus map_lane_ids [L] str, and dataset () str (:attr:`Scene.dataset`).

    D/samples/             the pair samples of the scenes for training, in shards
                           (:mod:`racbf.learn.shards`; written by ``racbf data prepare`` when
                           the ``learn`` extra is installed)

A scene's ``dataset`` label (in ``files`` and the keys of ``per_source``) is the dataset it was
recorded in where its source reads several (``scenarionet/waymo``, ``commonroad/NGSIM``), else
the source's name; its ``recording`` is the recording it was cut from, the unit a validation
split must keep whole (:func:`recording_of`). Folders written before these labels (no
``dataset`` / ``recording`` entries, no ``dataset`` array) still load: their scenes are labelled
with the summary's ``source`` (:func:`scene_labels`).
Version 1 files (no ``ego_id``) still load, with the ego ``"ego"``.
``seconds`` is the summed span ``(T − 1)·dt`` of the scenes. Scene files are stored zip
members with a fixed date (:func:`npz_bytes`), so the same scene gives the same bytes whoever
writes it and whenever. The directory is written next to its final place under a temporary
name and renamed at the end, so a failed run leaves no partial ``D``.

A resumable run (:class:`PrepareRun`, used by ``racbf data prepare``) builds its scenes in the
hidden folder ``.<name>.resume`` beside ``D``, one recording ``i`` of the source at a time::

    .D.resume/manifest.json      the run: source, path, options, recordings, input fingerprint
    .D.resume/00007/0000.npz     the scene files of recording 7, in order
    .D.resume/00007.json         its record ({"recording", "skipped", "scenes": [{"file",
                                 "bytes", "scene_id", "agents", "steps", "pairs", "types",
                                 "seconds"}]}), written after all its files

A recording counts as done only when its record reads back and every file it lists has the
listed size (each file and record is written atomically), so an interrupted run loses at most
the recordings it was preparing. A rerun whose manifest differs starts afresh (a ``.D.resume`` folder without racbf's
manifest is never deleted: the run stops with one line); the manifest
holds the SHA-256 of the input's contents (:func:`input_fingerprint`), so an input edited in
any way (even to the same size with an older modification time) is prepared again.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import zipfile
from collections.abc import Callable, Sequence
from itertools import pairwise
from pathlib import Path

import numpy as np

from racbf.atomic import json_safe, output_dir, write_bytes, write_json
from racbf.data.pairs import pairs as find_pairs
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.data.windows import recording_id
from racbf.errors import RacbfError

FORMAT, VERSION = "racbf-prepared", 2
READABLE_VERSIONS = (1, 2)
RUN_FORMAT = "racbf-prepare-run"  # the manifest of a resumable run's staging folder
MAX_MANIFEST_BYTES = 64 * 2**20  # a larger manifest.json is not one racbf wrote
ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # the earliest date a zip member can carry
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
    with output_dir(out, overwrite=overwrite, inputs=[path]) as tmp:
        (tmp / "scenes").mkdir()
        records = []
        for k, scene in enumerate(scenes):
            data, record = scene_file(scene, pairs_options)
            record["file"] = f"scenes/{k:05d}.npz"
            (tmp / record["file"]).write_bytes(data)
            records.append(record)
            if on_scene is not None:
                on_scene(scene)
        summary = make_summary(records, source, path, options, pairs_options)
        write_json(tmp / "summary.json", summary)
    return summary


def scene_file(scene: Scene, pairs_options: dict | None = None) -> tuple[bytes, dict]:
    """The npz bytes of ``scene`` with its pairs, and its record (its labels and the figures
    the summary sums: ``scene_id, dataset, recording, agents, steps, pairs, types {type:
    count}, seconds``)."""
    scene_pairs = find_pairs(scene, **(pairs_options or {}))
    types: dict[str, int] = {}
    for t in scene.agent_types:
        types[t] = types.get(t, 0) + 1
    record = {
        "scene_id": scene.scene_id,
        "dataset": scene.dataset,
        "recording": recording_of(scene),
        "agents": scene.num_agents,
        "steps": scene.num_steps,
        "pairs": len(scene_pairs),
        "types": types,
        "seconds": max(scene.num_steps - 1, 0) * scene.dt,
    }
    return npz_bytes(scene_arrays(scene, scene_pairs)), record


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """What ``np.savez`` writes (stored ``<name>.npy`` members), but with a fixed member date
    instead of the clock's, so that equal arrays always give equal bytes."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
        for name, array in arrays.items():
            member = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_DATE)
            with archive.open(member, "w", force_zip64=True) as handle:
                np.lib.format.write_array(handle, np.asanyarray(array), allow_pickle=False)
    return buffer.getvalue()


def make_summary(
    records: Sequence[dict],
    source: str,
    path: str | None,
    options: dict | None,
    pairs_options: dict | None,
) -> dict:
    """``summary.json`` of the scenes of ``records`` (:func:`scene_file`'s, plus ``file``);
    a record without a ``dataset`` (or an empty one) is labelled ``source``."""
    types: dict[str, int] = {}
    per_source: dict[str, dict] = {}
    files = []
    for record in records:
        label = record.get("dataset") or source
        group = per_source.setdefault(
            label, {"scenes": 0, "agents": {}, "pairs": 0, "seconds": 0.0}
        )
        group["scenes"] += 1
        group["pairs"] += int(record["pairs"])
        group["seconds"] += float(record["seconds"])
        for t, n in record["types"].items():
            types[t] = types.get(t, 0) + n
            group["agents"][t] = group["agents"].get(t, 0) + n
        entry = {k: record[k] for k in ("file", "scene_id", "agents", "steps", "pairs")}
        entry["dataset"] = label
        entry["recording"] = record.get("recording") or recording_id(record["scene_id"])
        files.append(entry)
    for group in per_source.values():
        group["agents"] = dict(sorted(group["agents"].items()))
    pairs = int(sum(r["pairs"] for r in records))
    seconds = float(sum(r["seconds"] for r in records))
    return {
        "format": FORMAT,
        "version": VERSION,
        "source": source,
        "path": None if path is None else str(path),
        "options": {k: _jsonable(v) for k, v in (options or {}).items()},
        "per_source": dict(sorted(per_source.items())) if per_source else {source: _empty()},
        "pairs_options": dict(pairs_options or {}),
        "scenes": len(records),
        "agents": int(sum(r["agents"] for r in records)),
        "vehicles": types.get("vehicle", 0),
        "pairs": pairs,
        "seconds": seconds,
        "files": files,
    }


def _empty() -> dict:
    return {"scenes": 0, "agents": {}, "pairs": 0, "seconds": 0.0}


def recording_of(scene: Scene) -> str:
    """The recording ``scene`` was cut from: its id without a window's ``@<start>``; for
    CommonRoad, whose benchmark IDs of one map are windows of one recording, the map part
    (:func:`racbf.data.sources.commonroad.recording_of`)."""
    if scene.dataset.split("/", 1)[0] == "commonroad":
        from racbf.data.sources.commonroad import recording_of as benchmark_recording

        return benchmark_recording(scene.scene_id)
    return recording_id(scene.scene_id)


def scene_labels(summary: dict) -> tuple[list[str], list[str]]:
    """The ``dataset`` and ``recording`` label of each scene of a prepared directory's
    summary, in ``files`` order; missing labels (folders written before them) are the
    summary's ``source`` and the scene's id without a window suffix."""
    source = str(summary.get("source") or "")
    datasets, recordings = [], []
    for f in summary["files"]:
        datasets.append(str(f.get("dataset") or source))
        recordings.append(str(f.get("recording") or recording_id(str(f.get("scene_id", "")))))
    return datasets, recordings


def _jsonable(value: object) -> object:
    """Options as JSON (dataclass configs become their repr, paths their str)."""
    plain = json_safe(value)
    if isinstance(plain, str | int | float | bool | type(None) | list | dict):
        return plain
    return repr(value)


def scene_arrays(scene: Scene, scene_pairs: np.ndarray) -> dict[str, np.ndarray]:
    """The npz arrays of one scene (see the module docstring)."""
    arrays = {
        "scene_id": np.array(scene.scene_id),
        "ego_id": np.array(scene.ego_id),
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
        "dataset": np.array(scene.dataset),
    }
    m = scene.map or SceneMap()
    lanes = m.lanes
    sets: dict[str, Sequence[np.ndarray | None]] = {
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
    if summary.get("version") not in READABLE_VERSIONS:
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
    for name in POLYLINE_SETS:
        if not np.isfinite(arrays[f"{name}_xy"]).all():
            raise RacbfError(f"{file}: {name} holds NaN or infinite coordinates")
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
            ego_id=str(arrays["ego_id"]) if "ego_id" in arrays else "ego",
            dataset=str(arrays["dataset"]) if "dataset" in arrays else "",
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


def input_fingerprint(path: str | Path | None) -> str | None:
    """``"sha256:<hex>"`` of everything under ``path`` (a file or a folder, links followed):
    each regular file's path relative to ``path``, size and contents, in sorted order, each
    file streamed through :func:`hashlib.file_digest` (bounded memory; reading the input once
    costs far less than preparing it). None for no path. RacbfError naming a file that cannot be read."""
    if path is None:
        return None
    root = Path(path)
    files = [root] if root.is_file() else sorted(f for f in root.rglob("*") if f.is_file())
    digest = hashlib.sha256()
    for file in files:
        name = "" if file == root else file.relative_to(root).as_posix()
        try:
            with file.open("rb") as handle:
                size = os.fstat(handle.fileno()).st_size
                content = hashlib.file_digest(handle, "sha256").hexdigest()  # streamed
        except OSError as err:
            raise RacbfError(f"{file}: cannot be read ({err.strerror or err})") from err
        digest.update(f"{len(name)}:{name}:{size}:{content};".encode())
    return f"sha256:{digest.hexdigest()}"


class PrepareRun:
    """The staging folder of a resumable prepare into ``out`` (module docstring): recordings
    ``0 .. n − 1`` of the manifest are written one by one, then :meth:`assemble` makes the
    prepared directory of them. The caller holds ``out``'s lock (:func:`racbf.atomic.lock`)."""

    def __init__(self, out: str | Path, manifest: dict):
        out = Path(out)
        self.root = out.with_name(f".{out.name}.resume")
        # as it reads back from disk (tuples as lists, ...), so that the two compare equal
        plain = json_safe({"format": RUN_FORMAT, **manifest})
        self.manifest = json.loads(json.dumps(plain, default=repr))
        self.recordings: list[str | None] = list(self.manifest["recordings"])
        stored = self._stored_manifest()
        if stored != self.manifest:
            if self.root.exists() or self.root.is_symlink():
                if not (isinstance(stored, dict) and stored.get("format") == RUN_FORMAT):
                    raise RacbfError(
                        f"{self.root}: exists and is not a racbf resume folder (no racbf "
                        "manifest.json in it); move it away, racbf deletes only its own"
                    )
                shutil.rmtree(self.root, ignore_errors=True)  # an earlier, different run's
            self.root.mkdir(parents=True)
            write_json(self.root / "manifest.json", self.manifest)

    def _stored_manifest(self) -> object:
        """The manifest of a racbf resume folder (a real folder holding a regular, small
        manifest.json), else None."""
        file = self.root / "manifest.json"
        try:
            if self.root.is_symlink() or not file.is_file() or file.is_symlink():
                return None
            if file.stat().st_size > MAX_MANIFEST_BYTES:
                return None
            return json.loads(file.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return None

    def done(self, i: int) -> dict | None:
        """The record of recording ``i`` if it is completely written, else None."""
        try:
            record = json.loads((self.root / f"{i:05d}.json").read_text())
            complete = record["recording"] == self.recordings[i] and all(
                (self.root / s["file"]).stat().st_size == s["bytes"] for s in record["scenes"]
            )
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError):
            return None
        return record if complete else None

    def write(self, i: int, scenes: Sequence[tuple[bytes, dict]], skipped: str | None) -> None:
        """Store recording ``i``: its scene files (``scene_file`` pairs), then its record."""
        folder = self.root / f"{i:05d}"
        shutil.rmtree(folder, ignore_errors=True)  # what an interrupted attempt left
        folder.mkdir()
        listed = []
        for j, (data, record) in enumerate(scenes):
            name = f"{folder.name}/{j:04d}.npz"
            write_bytes(self.root / name, data)
            listed.append({"file": name, "bytes": len(data), **record})
        entry = {"recording": self.recordings[i], "skipped": skipped, "scenes": listed}
        write_json(self.root / f"{i:05d}.json", entry)

    def assemble(
        self,
        into: Path,
        source: str,
        path: str | None,
        options: dict | None,
        pairs_options: dict | None,
    ) -> dict:
        """Move every recording's scene files, in order, into ``into/scenes/`` and write
        ``into/summary.json`` (:func:`make_summary`): ``into`` becomes the prepared directory."""
        records: list[dict] = []
        (into / "scenes").mkdir()
        for i in range(len(self.recordings)):
            record = self.done(i)
            if record is None:
                raise RacbfError(f"{self.root}: recording {i} was not prepared")
            for scene in record["scenes"]:
                name = f"scenes/{len(records):05d}.npz"
                os.replace(self.root / scene["file"], into / name)
                records.append({**scene, "file": name})
        summary = make_summary(records, source, path, options, pairs_options)
        write_json(into / "summary.json", summary)
        return summary

    def remove(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)
