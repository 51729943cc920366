"""Pair samples on disk in shards, so that training streams a corpus larger than memory.

A samples folder ``S`` (``D/samples`` of a prepared directory ``D``, written by ``racbf data
prepare``; or one ``racbf train`` builds beside its run for other sample settings)::

    S/manifest.json   {"format": "racbf-samples", "version": 2, "settings": {...},
                       "features": F, "types": [agent type names], "data": "blake2b:<hex>",
                       "scenes": [[rows, groups, t_min, t_max], ...] per scene,
                       "shards": [{"file", "rows", "bytes", "first_scene", "last_scene"}]}
    S/00000.npy       one structured array [rows] of :func:`record_dtype` per shard

Rows are the pair samples of :func:`racbf.learn.dataset.scene_samples` (features, c, worst, h,
the even share ½(α h + L_f h) and the raster keys scene / t / agent_i / agent_j), scene after scene, steps in order, plus
each sample's time on its recording's clock and its agents' type codes (into ``types``).
``scene`` is the scene's index in ``D/summary.json``'s ``files``. A shard ends at a scene
boundary once it holds at least ``shard_rows`` rows, so a (scene, step) group never spans two.
``settings`` (:func:`sample_settings`) are everything of a TrainConfig the samples depend on;
``data`` is :func:`racbf.learn.dataset.data_fingerprint` of the scenes and pairs they came from.

Every file is written atomically (:mod:`racbf.atomic`), the manifest last. A shard is read
only after its header's dtype and shape and the file's size agree with the manifest, and its
values are checked (scene range, finite numbers, type codes): a corrupt shard is a one-line
RacbfError naming the file. A folder of another version (version 1 had no even share) is not
read: :func:`samples_current` says so, and ``racbf train`` writes the samples anew.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from racbf import atomic
from racbf.data.scene import Scene
from racbf.errors import RacbfError
from racbf.learn.config import TrainConfig
from racbf.learn.dataset import DataDigest, check_finite_samples, scene_samples, strided

FORMAT, VERSION = "racbf-samples", 2
SAMPLES, MANIFEST = "samples", "manifest.json"
SHARD_ROWS = 65536  # rows a shard holds at least (≈ 10 MiB with the default features)
MAX_MANIFEST_BYTES = 256 * 2**20
NETWORK_ONLY = (
    "encoder",
    "feature_dim",
    "hidden",
    "negative_slopes",
    "pair_output",
    "gamma_bound",
)
MAX_HEADER_BYTES = 10000
HEADERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
FLOAT_FIELDS = ("features_i", "features_j", "c_i", "c_j", "worst_i", "worst_j", "h", "share")


def record_dtype(features: int) -> np.dtype:
    """The structured dtype of one row with ``features`` feature columns per view."""
    return np.dtype(
        [
            ("scene", "<i8"),
            ("t", "<i8"),
            ("agent_i", "<i8"),
            ("agent_j", "<i8"),
            ("features_i", "<f4", (features,)),
            ("features_j", "<f4", (features,)),
            ("c_i", "<f4"),
            ("c_j", "<f4"),
            ("worst_i", "<f4"),
            ("worst_j", "<f4"),
            ("h", "<f4"),
            ("share", "<f4"),
            ("time", "<f8"),
            ("type_i", "<i2"),
            ("type_j", "<i2"),
        ]
    )


def sample_settings(config: TrainConfig) -> dict:
    """What the samples of ``config`` depend on (as JSON): the feature settings of its model
    (not the network's layout), its barrier, α and step stride."""
    model = {k: v for k, v in asdict(config.model).items() if k not in NETWORK_ONLY}
    plain = {
        "model": model,
        "barrier": asdict(config.barrier),
        "alpha": config.loss.alpha,
        "step_stride": config.step_stride,
    }
    return json.loads(json.dumps(atomic.json_safe(plain)))


class ShardWriter:
    """Writes the samples of scene after scene into the folder ``folder`` (created)."""

    def __init__(self, folder: Path, config: TrainConfig, shard_rows: int = SHARD_ROWS):
        self.folder, self.config, self.shard_rows = Path(folder), config, shard_rows
        self.folder.mkdir(parents=True, exist_ok=True)
        self.types: list[str] = []
        self.scenes: list[list] = []
        self.shards: list[dict] = []
        self.pending: list[np.ndarray] = []
        self.pending_rows = 0
        self.digest = DataDigest()
        self.features: int | None = None

    def add(self, scene: Scene, rows: np.ndarray) -> None:
        """Append the samples of ``scene``'s pair rows ``[P, 3]`` (i, j, t), all steps (the
        writer keeps those of the config's step stride)."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
        self.digest.add(scene, rows)
        index = len(self.scenes)
        kept = strided(rows, self.config.step_stride)
        kept = kept[np.argsort(kept[:, 2], kind="stable")]  # by step
        c = self.config
        samples = scene_samples(scene, index, kept, c.model, c.barrier, c.loss.alpha)
        check_finite_samples(samples, scene)
        features = int(samples.features_i.shape[1])
        if self.features is None:
            self.features = features
        records = np.zeros(len(samples), dtype=record_dtype(self.features))
        for name in ("scene", "t", "agent_i", "agent_j", *FLOAT_FIELDS):
            records[name] = getattr(samples, name).numpy()
        clock = np.asarray(scene.timestamps, dtype=np.float64)
        records["time"] = clock[kept[:, 2]] if len(kept) else 0.0
        codes = np.array([self._code(t) for t in scene.agent_types] or [0], dtype=np.int16)
        records["type_i"], records["type_j"] = codes[kept[:, 0]], codes[kept[:, 1]]
        groups = len(np.unique(kept[:, 2]))
        times = records["time"]
        span = [float(times.min()), float(times.max())] if len(kept) else [0.0, 0.0]
        self.scenes.append([len(kept), groups, *span])
        if len(kept):
            self.pending.append(records)
            self.pending_rows += len(kept)
        if self.pending_rows >= self.shard_rows:
            self._flush()

    def _code(self, name: str) -> int:
        if name not in self.types:
            self.types.append(name)
        return self.types.index(name)

    def _flush(self) -> None:
        if not self.pending:
            return
        records = np.concatenate(self.pending)
        name = f"{len(self.shards):05d}.npy"
        data = _npy_bytes(records)
        atomic.write_bytes(self.folder / name, data)
        first, last = int(records["scene"][0]), int(records["scene"][-1])
        self.shards.append(
            {"file": name, "rows": len(records), "bytes": len(data), "first": first, "last": last}
        )
        self.pending, self.pending_rows = [], 0

    def close(self) -> dict:
        """Write the last shard and the manifest; returns the manifest."""
        self._flush()
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "settings": sample_settings(self.config),
            "features": self.features if self.features is not None else 0,
            "types": self.types,
            "data": self.digest.hexdigest(),
            "scenes": self.scenes,
            "shards": self.shards,
        }
        atomic.write_json(self.folder / MANIFEST, manifest, indent=None)  # type: ignore[arg-type]
        return manifest


def _npy_bytes(records: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, records, allow_pickle=False)
    return buffer.getvalue()


def write_samples(
    folder: Path, scenes: Iterable[tuple[Scene, np.ndarray]], config: TrainConfig
) -> dict:
    """Samples of every ``(scene, pair rows)`` into ``folder``; returns the manifest."""
    writer = ShardWriter(folder, config)
    for scene, rows in scenes:
        writer.add(scene, rows)
    return writer.close()


@dataclass(frozen=True)
class Samples:
    """A checked samples folder: its manifest's figures, for :func:`read_shard`."""

    folder: Path
    settings: dict
    dtype: np.dtype
    types: list[str]
    data: str
    scene_rows: np.ndarray  # [S] int64
    scene_groups: np.ndarray  # [S] int64
    scene_span: np.ndarray  # [S, 2] float64 first and last sample time
    shards: list[dict]

    @property
    def num_scenes(self) -> int:
        return len(self.scene_rows)

    def digest(self) -> str:
        """SHA-256 of the shard files' bytes (streamed: bounded memory)."""
        digest = hashlib.sha256()
        for shard in self.shards:
            file = self.folder / shard["file"]
            try:
                with file.open("rb") as handle:
                    digest.update(hashlib.file_digest(handle, "sha256").digest())
            except OSError as err:
                raise RacbfError(f"{file}: cannot be read ({err.strerror or err})") from err
        return f"sha256:{digest.hexdigest()}"


def samples_current(folder: Path) -> bool:
    """Whether ``folder`` holds a samples manifest of this :data:`VERSION` (False for none, for
    another version, or for a file that is not one: :func:`open_samples` names what is wrong)."""
    file = Path(folder) / MANIFEST
    try:
        if not file.is_file() or file.stat().st_size > MAX_MANIFEST_BYTES:
            return False
        manifest = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return (
        isinstance(manifest, dict)
        and manifest.get("format") == FORMAT
        and manifest.get("version") == VERSION
    )


def open_samples(folder: Path, scenes: int | None = None) -> Samples:
    """The checked manifest of the samples folder ``folder`` (of ``scenes`` scenes when given)."""
    file = Path(folder) / MANIFEST
    try:
        if file.stat().st_size > MAX_MANIFEST_BYTES:
            raise RacbfError(f"{file}: larger than {MAX_MANIFEST_BYTES} bytes, not a manifest")
        manifest = json.loads(file.read_text())
    except FileNotFoundError as err:
        raise RacbfError(f"{file}: missing (prepare the data again)") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RacbfError(f"{file}: not readable JSON ({err})") from err
    try:
        if manifest["format"] != FORMAT or manifest["version"] != VERSION:
            raise ValueError(f"not a {FORMAT} version {VERSION} manifest")
        features = int(manifest["features"])
        table = np.asarray(manifest["scenes"], dtype=np.float64).reshape(-1, 4)
        rows, groups = table[:, 0].astype(np.int64), table[:, 1].astype(np.int64)
        shards = [
            {k: s[k] for k in ("file", "rows", "bytes", "first", "last")}
            for s in manifest["shards"]
        ]
        if not 0 <= features <= 4096 or (rows < 0).any() or (groups > rows).any():
            raise ValueError("bad feature or row counts")
        if scenes is not None and len(rows) != scenes:
            raise ValueError(f"{len(rows)} scenes listed, the prepared data has {scenes}")
        if sum(int(s["rows"]) for s in shards) != int(rows.sum()):
            raise ValueError("the shards' rows do not add up to the scenes'")
        for s in shards:
            if Path(s["file"]).name != s["file"] or not 0 <= s["first"] <= s["last"] < len(rows):
                raise ValueError(f"bad shard entry {s['file']!r}")
        return Samples(
            Path(folder),
            dict(manifest["settings"]),
            record_dtype(features),
            [str(t) for t in manifest["types"]],
            str(manifest["data"]),
            rows,
            groups,
            table[:, 2:4].copy(),
            shards,
        )
    except (KeyError, TypeError, ValueError) as err:
        raise RacbfError(f"{file}: not a valid samples manifest ({err})") from err


def read_shard(samples: Samples, k: int) -> np.ndarray:
    """Shard ``k`` of ``samples`` as a ``[rows]`` structured array, after checking its header
    and size against the manifest (before anything is mapped) and its values."""
    entry = samples.shards[k]
    file = samples.folder / entry["file"]
    rows = int(entry["rows"])
    try:
        with file.open("rb") as handle:
            version = np.lib.format.read_magic(handle)
            if version not in HEADERS:
                raise ValueError(f"npy format version {version}")
            shape, fortran, dtype = HEADERS[version](handle, max_header_size=MAX_HEADER_BYTES)
            offset = handle.tell()
        size = file.stat().st_size
    except FileNotFoundError as err:
        raise RacbfError(f"{file}: missing sample shard") from err
    except (OSError, ValueError, SyntaxError) as err:
        raise RacbfError(f"{file}: corrupt sample shard ({' '.join(str(err).split())})") from err
    if dtype != samples.dtype or shape != (rows,) or fortran:
        raise RacbfError(
            f"{file}: holds {shape} {dtype}, the manifest lists ({rows},) {samples.dtype}"
        )
    if size != offset + rows * samples.dtype.itemsize or size != int(entry["bytes"]):
        raise RacbfError(f"{file}: {size} bytes, the manifest lists {entry['bytes']}")
    records = np.array(np.memmap(file, samples.dtype, "r", offset=offset, shape=(rows,)))
    _check_values(file, records, entry, len(samples.types))
    return records


def _check_values(file: Path, records: np.ndarray, entry: dict, types: int) -> None:
    scene = records["scene"]
    if len(records) and (scene.min() < entry["first"] or scene.max() > entry["last"]):
        raise RacbfError(f"{file}: scene indices outside {entry['first']}..{entry['last']}")
    for name in ("t", "agent_i", "agent_j"):
        if len(records) and records[name].min() < 0:
            raise RacbfError(f"{file}: negative {name}")
    for name in ("type_i", "type_j"):
        if len(records) and not (0 <= records[name].min() and records[name].max() < types):
            raise RacbfError(f"{file}: {name} codes outside the manifest's {types} types")
    for name in (*FLOAT_FIELDS, "time"):
        if not np.isfinite(records[name]).all():
            raise RacbfError(f"{file}: {name} holds NaN or infinite values")
