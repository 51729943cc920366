"""The data a training run streams: the samples folders (:mod:`racbf.learn.shards`) of its
scenes, each scene's source and recording, and the fingerprint ``--resume`` checks.

From scenes in memory (:func:`scene_data`: their samples are written to a scratch folder) or
from prepared directories (:func:`prepared_data`: their ``D/samples`` when written with the
run's sample settings, else samples written to a scratch folder from the scene files, one scene
at a time). The fingerprint (:func:`prepared_fingerprint`) is the
:func:`racbf.learn.dataset.data_fingerprint` of the scenes and pairs, whatever the settings.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from racbf.data.scene import Scene
from racbf.data.windows import recording_id
from racbf.errors import RacbfError
from racbf.learn.config import TrainConfig
from racbf.learn.dataset import DataDigest
from racbf.learn.shards import (
    SAMPLES,
    open_samples,
    sample_settings,
    samples_current,
    write_samples,
)
from racbf.learn.stream import Part


@dataclass(frozen=True)
class TrainingData:
    """Samples folders and the labels of their scenes (global scene index: the scenes of
    ``parts[0]``, then those of ``parts[1]``, ...).

    Attributes:
        types: agent type names of the global type codes.
        sources, recordings: ``[S]`` each scene's source and ``"source:recording"``.
        scene_of: the scene of a global index (rasters), loaded when asked for.
    """

    parts: list[Part]
    types: list[str]
    sources: list[str]
    recordings: list[str]
    scene_of: Callable[[int], Scene]

    @property
    def num_scenes(self) -> int:
        return len(self.sources)


def _parts(folders: Sequence[Path], scenes: Sequence[int]) -> tuple[list[Part], list[str]]:
    types: list[str] = []
    parts, offset = [], 0
    for folder, count in zip(folders, scenes, strict=True):
        samples = open_samples(folder, count)
        for t in samples.types:
            if t not in types:
                types.append(t)
        codes = np.array([types.index(t) for t in samples.types] or [0], dtype=np.int16)
        parts.append(Part(samples, offset, codes))
        offset += count
    return parts, types


def _labels(sources: Sequence[str], recordings: Sequence[str]) -> list[str]:
    return [f"{s}:{r}" for s, r in zip(sources, recordings, strict=True)]


def scene_data(
    scenes: Sequence[Scene],
    rows: Sequence[np.ndarray],
    sources: Sequence[str],
    recordings: Sequence[str] | None,
    config: TrainConfig,
    scratch: Path,
) -> TrainingData:
    """The samples of ``scenes`` and their pair rows ``[P_k, 3]``, written into ``scratch``."""
    write_samples(scratch, zip(scenes, rows, strict=True), config)
    parts, types = _parts([scratch], [len(scenes)])
    recording_of = (
        [str(r) for r in recordings]
        if recordings is not None
        else [recording_id(s.scene_id) for s in scenes]
    )
    return TrainingData(
        parts, types, list(sources), _labels(sources, recording_of), scenes.__getitem__
    )


def _scene_files(folder: Path, summary: dict) -> Iterator[tuple[Scene, np.ndarray]]:
    from racbf.data.prepared import load_scene_file

    for entry in summary["files"]:
        yield load_scene_file(folder / entry["file"])


def prepared_fingerprint(folders: Sequence[Path]) -> str:
    """Fingerprint of the scenes and pairs of the prepared directories ``folders`` (from
    their samples manifests, else from their scene files, read one at a time)."""
    from racbf.data.prepared import read_summary

    digests = []
    for folder in folders:
        summary = read_summary(folder)
        if samples_current(folder / SAMPLES):
            digests.append(open_samples(folder / SAMPLES, len(summary["files"])).data)
            continue
        digest = DataDigest()
        for scene, rows in _scene_files(folder, summary):
            digest.add(scene, rows)
        digests.append(digest.hexdigest())
    if len(digests) == 1:
        return digests[0]
    joined = hashlib.blake2b(";".join(digests).encode(), digest_size=16)
    return f"blake2b:{joined.hexdigest()}"


def prepared_data(folders: Sequence[Path], config: TrainConfig, scratch: Path) -> TrainingData:
    """The training data of the prepared directories ``folders``. A scene's source is its
    dataset label in ``summary.json`` (else the folder's ``source``, else its name), its
    recording ``files[].recording`` (:func:`racbf.data.prepared.scene_labels`)."""
    from racbf.data.prepared import load_scene_file, read_summary, scene_labels

    settings = sample_settings(config)
    samples_folders, counts, files = [], [], []
    sources: list[str] = []
    recordings: list[str] = []
    seen: set[Path] = set()
    for k, folder in enumerate(folders):
        if folder.resolve() in seen:
            raise RacbfError(f"--data {folder}: given twice")
        seen.add(folder.resolve())
        summary = read_summary(folder)
        datasets, groups = scene_labels({**summary, "source": summary.get("source") or folder.name})
        here = folder / SAMPLES
        if not (
            samples_current(here) and open_samples(here, len(summary["files"])).settings == settings
        ):
            here = scratch / f"{k:03d}"
            write_samples(here, _scene_files(folder, summary), config)
        samples_folders.append(here)
        counts.append(len(summary["files"]))
        files += [folder / f["file"] for f in summary["files"]]
        sources += datasets
        recordings += groups
    parts, types = _parts(samples_folders, counts)
    return TrainingData(
        parts,
        types,
        sources,
        _labels(sources, recordings),
        lambda index: load_scene_file(files[index])[0],
    )
