"""``csv`` source: INTERACTION-dataset track files, the simplest way to bring any data.

A path is one ``*.csv`` file or a folder of ``vehicle_tracks_*.csv`` (else every ``*.csv``; a
file of a folder that cannot be read is skipped with one line naming it,
:mod:`racbf.data.skipped`).
Each file has exactly the INTERACTION columns

    track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width

(x, y: box centre in one fixed map frame, m; psi_rad: heading; length, width: box, m; vx, vy
are checked but not used: velocities come from the Bézier fit like for every source).
``timestamp_ms`` must be on a regular grid (INTERACTION: 100 ms) up to jitter: the tracks are
interpolated onto a uniform one (:mod:`racbf.data.resample`). A file is one recording,
``<file stem>``, cut into windows like every source (:mod:`racbf.data.windows`). The older
option ``scene_length_s`` instead cuts it into consecutive scenes ``<file stem>_<k>`` fitted
separately (default None: off). INTERACTION maps are Lanelet2 files; they are not read,
so these scenes have no map.

Rows in error messages count like a spreadsheet: the header is row 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from racbf.data.fitting import FitConfig
from racbf.data.resample import time_grid
from racbf.data.scene import Scene
from racbf.data.skipped import load_each
from racbf.data.sources import (
    check_columns,
    check_finite,
    check_positive,
    fit_config,
    input_path,
    scene_from_tracks,
)
from racbf.errors import RacbfError

if TYPE_CHECKING:
    import pandas as pd

COLUMNS = (
    "track_id",
    "frame_id",
    "timestamp_ms",
    "agent_type",
    "x",
    "y",
    "vx",
    "vy",
    "psi_rad",
    "length",
    "width",
)
INT_COLUMNS = ("track_id", "frame_id", "timestamp_ms")
FLOAT_COLUMNS = ("x", "y", "vx", "vy", "psi_rad", "length", "width")
# agent_type -> Scene type; anything else (e.g. "pedestrian/bicycle") is "other"
TYPES = {
    "car": "vehicle",
    "truck": "vehicle",
    "bus": "vehicle",
    "van": "vehicle",
    "vehicle": "vehicle",
    "pedestrian": "pedestrian",
    "bicycle": "cyclist",
    "cyclist": "cyclist",
    "motorcycle": "cyclist",
}


def load_csv_scenes(
    path: str | Path, scene_length_s: float | None = None, fit: FitConfig | dict | None = None
) -> list[Scene]:
    """Scenes of every track file under ``path`` (see the module docstring)."""
    config = fit_config(fit)
    return load_each(
        path,
        csv_files(path),
        lambda file: scenes_of_table(read_track_file(file), file, scene_length_s, config),
        "track file(s)",
    )


def csv_files(path: str | Path | None) -> list[Path]:
    """The track files of ``path``: itself, or the ``vehicle_tracks_*.csv`` of a folder."""
    if path is None:
        raise RacbfError("the csv source needs --path (a track file or a folder of them)")
    path = input_path(path)
    if path.is_file():
        return [path]
    tracks = [p for p in path.glob("vehicle_tracks_*.csv") if p.is_file()]  # no FIFO is read
    files = sorted(tracks) or sorted(p for p in path.glob("*.csv") if p.is_file())
    if not files:
        raise RacbfError(f"{path}: no vehicle_tracks_*.csv or *.csv files")
    return files


def read_track_file(path: Path) -> dict[str, np.ndarray]:
    """Read and check one track file -> column arrays (plus ``row``, the spreadsheet row)."""
    import pandas as pd

    _check_text(path)
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False, na_filter=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise RacbfError(f"{path}: not a valid CSV file ({' '.join(str(err).split())})") from err
    check_columns(str(path), [c.strip() for c in frame.columns], COLUMNS, extra_ok=False)
    frame.columns = [c.strip() for c in frame.columns]
    if len(frame) == 0:
        raise RacbfError(f"{path}: no data rows")
    table = {"row": np.arange(len(frame)) + 2, "agent_type": frame["agent_type"].to_numpy(str)}
    for column in INT_COLUMNS + FLOAT_COLUMNS:
        table[column] = _numbers(path, frame[column], column, table["row"], column in INT_COLUMNS)
    for column in ("length", "width"):
        check_positive(str(path), table[column], column, table["row"])
    _check_time(path, table)
    return table


def _check_text(path: Path) -> None:
    """Reject empty and binary files before parsing."""
    with open(path, "rb") as f:
        head = f.read(8192)
    if not head.strip():
        raise RacbfError(f"{path}: empty file")
    if b"\0" in head:
        raise RacbfError(f"{path}: binary file, not a CSV text file")


def _numbers(
    path: Path, text: pd.Series, column: str, rows: np.ndarray, integer: bool
) -> np.ndarray:
    """Parse one column of strings into numbers, naming the first bad row."""
    import pandas as pd

    values = pd.to_numeric(text.str.strip(), errors="coerce").to_numpy(np.float64)
    literal_nan = text.str.strip().str.lower().isin(["nan", "+nan", "-nan"]).to_numpy()
    unparsed = np.isnan(values) & ~literal_nan
    if unparsed.any():
        k = int(np.argmax(unparsed))
        raise RacbfError(
            f"{path}: row {rows[k]}, column {column!r}: not a number ({text.iloc[k]!r})"
        )
    check_finite(str(path), values, column, rows)
    if integer and np.any(values != np.round(values)):
        k = int(np.argmax(values != np.round(values)))
        raise RacbfError(
            f"{path}: row {rows[k]}, column {column!r}: not an integer ({text.iloc[k]!r})"
        )
    return values.astype(np.int64) if integer else values


def _check_time(path: Path, table: dict[str, np.ndarray]) -> None:
    """Frames and timestamps strictly increase along each track (in file order), and all rows
    of one frame share its timestamp."""
    order = np.lexsort((table["row"], table["track_id"]))
    track, rows = table["track_id"][order], table["row"][order]
    same = track[1:] == track[:-1]
    d_frame = np.diff(table["frame_id"][order])
    d_time = np.diff(table["timestamp_ms"][order])
    checks = (
        (same & (d_frame == 0), "frame_id", "duplicate frame"),
        (same & (d_frame < 0), "frame_id", "time goes backwards"),
        (same & (d_frame > 0) & (d_time <= 0), "timestamp_ms", "time goes backwards"),
    )
    for bad, column, what in checks:
        if bad.any():
            k = int(np.argmax(bad))
            raise RacbfError(
                f"{path}: row {rows[k + 1]}, column {column!r}: {what} in track {track[k]}"
            )
    frames, first = np.unique(table["frame_id"], return_index=True)
    frame_time = table["timestamp_ms"][first][np.searchsorted(frames, table["frame_id"])]
    if np.any(table["timestamp_ms"] != frame_time):
        row = table["row"][np.argmax(table["timestamp_ms"] != frame_time)]
        raise RacbfError(
            f"{path}: row {row}, column 'timestamp_ms': differs from another row of the same frame"
        )


def scenes_of_table(
    table: dict[str, np.ndarray], path: Path, scene_length_s: float | None, fit: FitConfig
) -> list[Scene]:
    """Cut the checked track table of ``path`` into scenes of ``scene_length_s``."""
    name = path.stem
    stamps, index = np.unique(table["timestamp_ms"], return_inverse=True)
    grid = time_grid(str(path), stamps / 1000.0, "timestamp_ms")
    dt = grid.dt
    tracks, agent = np.unique(table["track_id"], return_inverse=True)
    values = np.stack([table[c] for c in ("x", "y", "psi_rad", "length", "width")], axis=1)
    data, valid = grid.scatter(agent, index, values, len(tracks), angles=(2,))
    types = {a: TYPES.get(t.strip().lower(), "other") for a, t in zip(agent, table["agent_type"])}
    length = valid.shape[1] if not scene_length_s else max(2, round(scene_length_s / dt))
    scenes = []
    for k, lo in enumerate(range(0, valid.shape[1], length)):
        part = slice(lo, lo + length)
        if valid[:, part].any(axis=0).sum() < 2:
            continue
        sizes = _median_extents(data[:, part, 3:], valid[:, part])
        scenes.append(
            scene_from_tracks(
                name if length >= valid.shape[1] else f"{name}_{k}",
                dt,
                data[:, part, :2],
                data[:, part, 2],
                valid[:, part],
                [str(t) for t in tracks],
                [types[a] for a in range(len(tracks))],
                sizes,
                None,
                fit,
                source=str(path),
            )
        )
    return scenes


def _median_extents(sizes: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per-agent median (length, width) over valid steps: ``[A, T, 2]`` -> ``[A, 2]``."""
    out = np.ones((valid.shape[0], 2))
    for a in np.nonzero(valid.any(axis=1))[0]:
        out[a] = np.median(sizes[a, valid[a]], axis=0)
    return out
