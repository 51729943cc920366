"""Dataset adapters: each translates one format into :class:`~racbf.data.scene.Scene`.

Every adapter ends in :func:`scene_from_tracks`: raw positions and headings on a uniform time
grid are fitted (:mod:`racbf.data.fitting`) into the states and inputs of eq. 10. The helpers
here are the checks all adapters share, so every bad file is reported the same way.

Plausibility bounds (:func:`check_plausible`, applied by every adapter through
:func:`scene_from_tracks`'s ``source``): a finite but absurd value (a coordinate of 1e308 m, a
box of 1e308 m, a step of 1e-300 s) would overflow the fit into inf, so it is refused. Positions
lie within ±:data:`MAX_COORDINATE_M` m (UTM coordinates stay below 1e7 m), lengths and widths
in (0, :data:`MAX_EXTENT_M`] m, the time step in [:data:`MIN_DT_S`, :data:`MAX_DT_S`] s, and a
scene's size is bounded before its dense arrays are allocated
(:func:`racbf.data.resample.check_scene_size`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from racbf.data.fitting import FitConfig, fit_tracks
from racbf.data.resample import check_scene_size as check_scene_size  # shared by the adapters
from racbf.data.scene import Scene, SceneMap
from racbf.errors import RacbfError
from racbf.geometry import arctan2

MAX_COORDINATE_M = 1e7  # m, |x| and |y| of a position
MAX_EXTENT_M = 100.0  # m, a box's length or width
MIN_DT_S, MAX_DT_S = 1e-3, 10.0  # s, the time step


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
    source: str | None = None,
) -> Scene:
    """Fit raw tracks into a :class:`Scene`; agents never valid are dropped.

    Args:
        source: the file the tracks were read from; when given, :func:`check_plausible`
            checks them first and names it.
        positions: ``[A, T, 2]`` observed box centres in the scene frame, m.
        yaw: ``[A, T]`` observed headings, rad.
        valid: ``[A, T]`` bool, observed samples.
        extents: ``[A, 2]`` (length, width), m.
    """
    if source is not None:
        check_plausible(source, dt, positions, valid, extents, agent_ids)
    keep = np.asarray(valid, dtype=bool).any(axis=1)
    valid = np.asarray(valid, dtype=bool)[keep]
    fitted = fit_tracks(positions[keep], yaw[keep], valid, dt, fit or FitConfig())
    return Scene(
        scene_id=scene_id,
        dt=float(dt),
        timestamps=np.arange(valid.shape[1]) * float(dt),
        agent_ids=[str(a) for a, k in zip(agent_ids, np.asarray(keep), strict=True) if k],
        agent_types=[str(a) for a, k in zip(agent_types, np.asarray(keep), strict=True) if k],
        extents=np.asarray(extents, dtype=np.float64)[keep],
        states=fitted.states,
        inputs=fitted.inputs,
        valid=valid,
        map=scene_map,
        ego_id=str(ego_id),
    )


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


def check_dt(path: str, dt: float, field: str = "dt") -> float:
    """``dt`` (s) as a float; a RacbfError naming ``field`` unless in [MIN_DT_S, MAX_DT_S]."""
    try:
        value, shown = float(dt), f"{float(dt):g}"
    except (TypeError, ValueError):
        value, shown = float("nan"), repr(dt)
    if not MIN_DT_S <= value <= MAX_DT_S:
        raise RacbfError(
            f"{path}: {field} {shown}: the time step must lie in [{MIN_DT_S:g}, {MAX_DT_S:g}] s"
        )
    return value


def check_plausible(
    path: str,
    dt: float,
    positions: np.ndarray,
    valid: np.ndarray,
    extents: np.ndarray,
    agent_ids: Sequence[str],
) -> None:
    """Raise a RacbfError naming the file, agent and field of the first implausible value
    (the module docstring's bounds; NaN fails too).

    Args:
        dt: time step, s.
        positions: ``[A, T, 2]`` box centres, m (checked where ``valid [A, T]``).
        extents: ``[A, 2]``, or per sample ``[A, T, 2]`` (length, width), m.
    """
    check_dt(path, dt)
    valid = np.asarray(valid, dtype=bool)
    xy = np.asarray(positions, dtype=np.float64)
    far = valid & ~(np.abs(xy) <= MAX_COORDINATE_M).all(axis=-1)
    if far.any():
        a, k = np.argwhere(far)[0]
        raise RacbfError(
            f"{path}: agent {agent_ids[a]}, step {k}: position ({xy[a, k, 0]:g}, "
            f"{xy[a, k, 1]:g}) m: coordinates must lie within ±{MAX_COORDINATE_M:g} m"
        )
    size = np.asarray(extents, dtype=np.float64)
    used = valid if size.ndim == 3 else valid.any(axis=1)
    wrong = used & ~((size > 0) & (size <= MAX_EXTENT_M)).all(axis=-1)
    if wrong.any():
        at = tuple(np.argwhere(wrong)[0])
        length, width = size[at]
        raise RacbfError(
            f"{path}: agent {agent_ids[at[0]]}: extent (length {length:g}, width {width:g}) m "
            f"must lie in (0, {MAX_EXTENT_M:g}] m"
        )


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
