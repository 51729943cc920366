"""Dataset adapters: each translates one format into :class:`~racbf.data.scene.Scene`.

Every adapter ends in :func:`scene_from_tracks`: raw positions and headings on a uniform time
grid are fitted (:mod:`racbf.data.fitting`) into the states and inputs of eq. 10. The helpers
here are the checks all adapters share, so every bad file is reported the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from racbf.data.fitting import FitConfig, fit_tracks
from racbf.data.scene import Scene, SceneMap
from racbf.errors import RacbfError
from racbf.geometry import arctan2


def input_path(path: str | Path) -> Path:
    """``path`` if it is a regular file or a folder (links followed); its only check is a
    ``stat``, so a FIFO is never opened (nothing blocks).

    Raises:
        RacbfError: ``path`` does not exist, or is something else (a device such as
            ``/dev/zero``, a FIFO, a socket).
    """
    path = Path(path)
    if not path.exists():
        raise RacbfError(f"{path}: no such file or directory")
    if not path.is_file() and not path.is_dir():
        raise RacbfError(f"{path}: not a regular file or folder (a device, FIFO or socket)")
    return path


def fit_config(fit: FitConfig | dict | None) -> FitConfig:
    """A :class:`FitConfig` from None (defaults), a config, or a dict of its fields."""
    if fit is None:
        return FitConfig()
    if isinstance(fit, FitConfig):
        return fit
    try:
        return FitConfig(**fit)
    except (TypeError, ValueError) as err:
        raise RacbfError(f"fit options: {err}") from err


def scene_from_tracks(
    scene_id: str,
    dt: float,
    positions: np.ndarray,
    yaw: np.ndarray,
    valid: np.ndarray,
    agent_ids: Sequence[str],
    agent_types: Sequence[str],
    extents: np.ndarray,
    scene_map: SceneMap | None = None,
    fit: FitConfig | None = None,
    ego_id: str = "ego",
) -> Scene:
    """Fit raw tracks into a :class:`Scene`; agents never valid are dropped.

    Args:
        positions: ``[A, T, 2]`` observed box centres in the scene frame, m.
        yaw: ``[A, T]`` observed headings, rad.
        valid: ``[A, T]`` bool, observed samples.
        extents: ``[A, 2]`` (length, width), m.
    """
    keep = np.asarray(valid, dtype=bool).any(axis=1)
    valid = np.asarray(valid, dtype=bool)[keep]
    fitted = fit_tracks(positions[keep], yaw[keep], valid, dt, fit or FitConfig())
    return Scene(
        scene_id=scene_id,
        dt=float(dt),
        timestamps=np.arange(valid.shape[1]) * float(dt),
        agent_ids=[str(a) for a, k in zip(agent_ids, keep, strict=True) if k],
        agent_types=[str(a) for a, k in zip(agent_types, keep, strict=True) if k],
        extents=np.asarray(extents, dtype=np.float64)[keep],
        states=fitted.states,
        inputs=fitted.inputs,
        valid=valid,
        map=scene_map,
        ego_id=str(ego_id),
    )


def time_grid(
    path: str, stamps_s: np.ndarray, what: str = "timestamps"
) -> tuple[float, np.ndarray]:
    """Uniform grid of sorted unique ``stamps_s [K]`` (s) -> (dt, step index of each stamp [K]).

    dt is the span over the number of median spacings in it (so small jitter of the stamps
    does not accumulate), rounded to 1 ms when within 0.1 % of it (else 1 µs: Waymo's
    stamps run ~0.14 % fast, and rounding would misplace the last ones); every stamp
    must lie within 25 % of dt of its grid point.
    """
    if stamps_s.shape[0] < 2:
        return 0.1, np.zeros(stamps_s.shape[0], dtype=np.int64)
    if np.any(np.diff(stamps_s) <= 0):
        raise RacbfError(f"{path}: {what} are not increasing")
    span = float(stamps_s[-1] - stamps_s[0])
    dt = span / max(1, round(span / float(np.median(np.diff(stamps_s)))))
    dt = round(dt, 3) if abs(dt - round(dt, 3)) < 1e-3 * dt else round(dt, 6)
    steps = np.round((stamps_s - stamps_s[0]) / dt)
    off = np.abs(stamps_s - stamps_s[0] - steps * dt)
    if np.any(off > 0.25 * dt) or np.any(np.diff(steps) == 0):
        k = int(np.argmax(off))
        raise RacbfError(
            f"{path}: {what} are not on a regular {dt:g} s grid (at {stamps_s[k]:g} s)"
        )
    return dt, steps.astype(np.int64)


def check_finite(
    path: str, values: np.ndarray, column: str, rows: np.ndarray | None = None
) -> None:
    """Raise a RacbfError naming the first row where ``values [R]`` is NaN or infinite."""
    bad = ~np.isfinite(values)
    if bad.any():
        k = int(np.argmax(bad))
        row = k if rows is None else int(rows[k])
        raise RacbfError(f"{path}: row {row}, column {column!r}: not finite ({values[k]})")


def check_positive(
    path: str, values: np.ndarray, column: str, rows: np.ndarray | None = None
) -> None:
    """Raise a RacbfError naming the first row where ``values [R]`` is not > 0."""
    bad = ~(values > 0)
    if bad.any():
        k = int(np.argmax(bad))
        row = k if rows is None else int(rows[k])
        raise RacbfError(f"{path}: row {row}, column {column!r}: must be positive ({values[k]})")


def check_columns(path: str, found: Sequence[str], expected: Sequence[str], extra_ok: bool) -> None:
    """Raise a RacbfError for missing (or, unless ``extra_ok``, unexpected) columns."""
    missing = [c for c in expected if c not in found]
    if missing:
        raise RacbfError(f"{path}: missing column(s) {', '.join(missing)}")
    extra = [c for c in found if c not in expected]
    if extra and not extra_ok:
        raise RacbfError(f"{path}: unexpected column(s) {', '.join(map(str, extra))}")


def dense(
    agent: np.ndarray, step: np.ndarray, values: np.ndarray, num_agents: int, num_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Scatter rows (agent [R], step [R], values [R, C]) -> (``[A, T, C]``, valid ``[A, T]``)."""
    out = np.zeros((num_agents, num_steps, values.shape[1]))
    valid = np.zeros((num_agents, num_steps), dtype=bool)
    out[agent, step] = values
    valid[agent, step] = True
    return out, valid


def check_heading_matches_motion(
    path: str,
    yaw: np.ndarray,
    velocity: np.ndarray,
    valid: np.ndarray,
    *,
    min_speed: float = 2.0,
    max_disagreeing: float = 0.5,
) -> None:
    """Raise a RacbfError when the recorded headings disagree with the recorded velocities.

    Where a format stores both (ScenarioNet, AV2 motion forecasting, CSV ``vx, vy``), a heading
    in the wrong unit (degrees) or convention would silently give wrong fitted speeds. Over the
    samples moving faster than ``min_speed`` (m/s), forward or backward motion along the heading
    (|cos(θ − atan2(vy, vx))| ≥ cos 30°) must hold for more than ``1 − max_disagreeing`` of them
    (reversing, and noisy headings of slow or turning agents, stay allowed).

    Args:
        yaw: ``[...]`` headings, rad.
        velocity: ``[..., 2]`` (vx, vy), m/s, same frame.
        valid: ``[...]`` bool, observed samples.
    """
    yaw = np.asarray(yaw, dtype=np.float64)
    vel = np.asarray(velocity, dtype=np.float64)
    speed = np.hypot(vel[..., 0], vel[..., 1])
    moving = np.asarray(valid, dtype=bool) & (speed > min_speed) & np.isfinite(yaw)
    if moving.sum() < 10:
        return
    motion = arctan2(vel[..., 1], vel[..., 0])
    agree = np.abs(np.cos(yaw[moving] - motion[moving])) >= np.cos(np.deg2rad(30.0))
    wrong = 1.0 - float(agree.mean())
    if wrong > max_disagreeing:
        raise RacbfError(
            f"{path}: headings disagree with the direction of motion on {100 * wrong:.0f} % of "
            f"moving samples (headings must be radians, counter-clockwise from +x)"
        )
