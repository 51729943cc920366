"""``racbf data prepare``: load a source, fit states and inputs, find pairs, write the prepared
dataset (:mod:`racbf.data.prepared`), recording by recording: in parallel on Ray with
``workers > 1``, and resumable.

The units of work are the source's recordings (:func:`racbf.data.loader.recordings`: a file
or log folder each). One worker loads, fits, windows and pairs a recording and returns its
scene files; the driver stores them in the run's staging folder
(:class:`~racbf.data.prepared.PrepareRun`, beside ``--out``) as they arrive and holds the lock
of ``--out`` for the whole run (:mod:`racbf.atomic`). A run that is killed or interrupted is
resumed by running the same command again: it skips the recordings already stored. A bad
input (a RacbfError) ends the run and removes the staging folder, since a rerun would fail the
same way; any other failure keeps it. A recording of a folder that cannot be read is skipped
instead, with one line naming it (:mod:`racbf.data.skipped`, counted by the command). The output is the same, byte for byte, whatever the
number of workers, and the same as :func:`~racbf.data.prepared.save_prepared` of
:func:`~racbf.data.load_scenes` of the whole path, plus ``D/samples``: the pair samples
training streams (:func:`write_pair_samples`). Every scene is checked finite
(:func:`check_finite_output`) before anything of its recording is stored: a value the fit
overflowed is that recording's RacbfError, never an inf in the output.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Generator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from racbf.data import load_scenes
from racbf.data.fitting import FitConfig
from racbf.data.loader import (
    SOURCES,
    check_options,
    recordings,
    register_source,
    skips_bad_recordings,
)
from racbf.data.prepared import PrepareRun, input_fingerprint, scene_file
from racbf.data.scene import Scene
from racbf.data.skipped import skip
from racbf.errors import RacbfError


def load(source: str, path: str | None, options: dict, fit: FitConfig) -> list[Scene]:
    """Scenes of ``source`` fitted with ``fit`` (an ``-o fit=...`` option wins); at least one."""
    scenes = load_scenes(source, path, **{"fit": fit, **options})
    if not scenes:
        raise RacbfError(f"{path}: the {source} source found no scenes")
    return scenes


@dataclass(frozen=True)
class RecordingJob:
    """One recording to prepare; plain data, as it travels to a Ray worker.

    Attributes:
        target: the source's ``"module:function"`` (a worker process never saw a source
            registered at run time).
        options: :func:`~racbf.data.load_scenes` options, ``fit`` included.
        skip_bad: a bad recording is skipped with a warning instead of ending the run.
    """

    source: str
    target: str
    recording: str | None
    options: dict
    pairs_options: dict
    skip_bad: bool


@dataclass(frozen=True)
class RecordingResult:
    """The scene files of a recording (:func:`~racbf.data.prepared.scene_file` pairs), or
    why it was skipped, or the error that ends the run (returned, not raised, so that the
    driver raises it as the one-line RacbfError it is)."""

    scenes: list[tuple[bytes, dict]] = field(default_factory=list)
    skipped: str | None = None
    error: str | None = None


def prepare_recording(job: RecordingJob) -> RecordingResult:
    """Load, fit, window and pair one recording (in a Ray worker or in-process)."""
    if SOURCES.get(job.source) != job.target:
        register_source(job.source, job.target)
    try:
        scenes = load_scenes(job.source, job.recording, **job.options)
        for scene in scenes:
            check_finite_output(job.recording, scene)
    except RacbfError as err:
        return (
            RecordingResult(skipped=str(err)) if job.skip_bad else RecordingResult(error=str(err))
        )
    try:
        return RecordingResult([scene_file(scene, job.pairs_options) for scene in scenes])
    except RacbfError as err:
        return RecordingResult(error=str(err))


def check_finite_output(recording: str | None, scene: Scene) -> None:
    """Raise a RacbfError naming ``recording``, the scene and the field when a number the
    prepared output would hold (time stamps, extents, valid states and inputs, map
    vertices) is NaN or infinite."""
    m = scene.map
    lines: list[np.ndarray | None] = [] if m is None else [*m.drivable_areas, *m.crossings]
    for lane in [] if m is None else m.lanes:
        lines += [lane.centerline, lane.left_boundary, lane.right_boundary]
    fields = {
        "timestamps": scene.timestamps,
        "extents": scene.extents,
        "states": scene.states[scene.valid],
        "inputs": scene.inputs[scene.valid],
        "map vertices": np.concatenate([np.ravel(p) for p in lines if p is not None] + [[]]),
    }
    for name, values in fields.items():
        if not np.isfinite(np.asarray(values, dtype=np.float64)).all():
            raise RacbfError(
                f"{recording}: scene {scene.scene_id}: the prepared {name} are not finite "
                "(the input's magnitudes overflow the fit)"
            )


def run_prepare(
    source: str,
    path: str | None,
    out: Path,
    options: dict,
    fit: FitConfig,
    pairs_options: dict,
    overwrite: bool,
    progress: bool = True,
    workers: int = 1,
    ray_address: str | None = None,
    note: Callable[[str], None] | None = None,
) -> dict:
    """Prepare ``source`` at ``path`` into ``out`` (module docstring); returns the summary.

    Args:
        workers: recordings prepared at once; above 1 (or with ``ray_address``) on Ray.
        ray_address: an existing Ray cluster (its nodes must see ``path`` and ``out``'s
            parent at the same place).
        note: told when the run resumes an interrupted one.
    """
    from racbf import atomic

    if workers < 1:
        raise RacbfError(f"--workers must be at least 1, got {workers}")
    out = Path(out)
    atomic.check_output(out, overwrite=overwrite, inputs=[path])  # before any (long) work
    load_options = {"fit": fit, **options}
    check_options(source, path, **load_options)
    items = recordings(source, path)
    skip_bad = skips_bad_recordings(source, path)
    jobs = [
        RecordingJob(source, SOURCES[source], r, load_options, dict(pairs_options), skip_bad)
        for r in items
    ]
    summary_options = {**options, "fit": options.get("fit", asdict(fit))}
    manifest = {
        "source": source,
        "path": None if path is None else str(Path(path).resolve()),
        "options": summary_options,
        "pairs_options": pairs_options,
        "recordings": items,
        "inputs": input_fingerprint(path),
    }
    with atomic.output_dir(out, overwrite=overwrite, inputs=[path]) as tmp:
        run = PrepareRun(out, manifest)
        try:
            _prepare_all(run, jobs, workers, ray_address, progress, note)
            summary = run.assemble(tmp, source, path, summary_options, pairs_options)
            if summary["scenes"] == 0:
                raise RacbfError(f"{path}: the {source} source found no scenes")
            write_pair_samples(tmp, summary)
        except RacbfError:
            run.remove()
            raise
    run.remove()
    return summary


def write_pair_samples(folder: Path, summary: dict) -> None:
    """The pair samples of the default training settings into ``folder/samples``
    (:mod:`racbf.learn.shards`), from the scene files, one scene at a time; nothing without
    the ``learn`` extra (``racbf train`` then writes them itself)."""
    try:
        from racbf.learn.config import TrainConfig
        from racbf.learn.shards import SAMPLES, write_samples
    except ImportError:
        return
    from racbf.data.prepared import load_scene_file

    scenes = (load_scene_file(folder / entry["file"]) for entry in summary["files"])
    write_samples(folder / SAMPLES, scenes, TrainConfig())


def _prepare_all(
    run: PrepareRun,
    jobs: Sequence[RecordingJob],
    workers: int,
    address: str | None,
    progress: bool,
    note: Callable[[str], None] | None,
) -> None:
    """Prepare every recording ``run`` does not hold yet and store it there."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn

    todo = []
    for i in range(len(jobs)):
        record = run.done(i)
        if record is None:
            todo.append(i)
        elif record.get("skipped") is not None:
            skip(record["skipped"])
    if note is not None and len(todo) < len(jobs):
        note(f"resuming: {len(jobs) - len(todo)} of {len(jobs)} recordings already prepared")
    columns = (SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, transient=True, disable=not progress) as bar:
        task = bar.add_task(
            f"preparing {jobs[0].source} recordings",
            total=len(jobs),
            completed=len(jobs) - len(todo),
        )
        with contextlib.closing(_results(jobs, todo, workers, address)) as results:
            for i, result in results:
                if result.error is not None:
                    raise RacbfError(result.error)
                if result.skipped is not None:
                    skip(result.skipped)
                run.write(i, result.scenes, result.skipped)
                bar.advance(task)


def _results(
    jobs: Sequence[RecordingJob], todo: list[int], workers: int, address: str | None
) -> Generator[tuple[int, RecordingResult], None, None]:
    """``(i, result)`` of each recording of ``todo``: in order in-process, or on Ray."""
    if workers == 1 and address is None:
        for i in todo:
            yield i, prepare_recording(jobs[i])
        return
    from racbf.data.parallel import ray_imap

    order = sorted(todo, key=lambda i: -_size(jobs[i].recording))  # largest first: balance
    with contextlib.closing(
        ray_imap(prepare_recording, [jobs[i] for i in order], workers, address)
    ) as finished:
        for k, result in finished:
            yield order[k], result


def _size(recording: str | None) -> int:
    return 0 if recording is None else sum(f.stat().st_size for f in _files(Path(recording)))


def _files(path: Path) -> list[Path]:
    return [path] if path.is_file() else [f for f in path.rglob("*") if f.is_file()]
