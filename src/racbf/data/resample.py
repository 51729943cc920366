"""A recording's time stamps -> one uniform time grid, and its samples interpolated onto it.

Recorded stamps are not exactly uniform (Waymo's spacings range over 0.0986–0.1002 s and drift
unevenly over a 20 s scene; AV2 sweeps jitter by milliseconds), while every scene is on a grid
``t_k = t_0 + k·dt`` (eq. 10's step). :func:`time_grid` accepts sorted stamps ``t_i`` whose
every spacing is within :data:`SPACING_TOLERANCE` (25 %) of a step of a whole number ``n_i ≥ 1``
of steps, the nominal step being the median spacing (a spacing of about ``n`` steps is ``n − 1``
missing steps). Stamp ``i`` is grid step ``k_i = n_0 + … + n_{i−1}``; the step is the span over
the number of steps in it, ``dt = (t_K − t_0) / k_K`` (the grid ends on the last stamp), rounded
to 1 ms where that moves the grid's end by at most :data:`END_TOLERANCE` of a step (AV2's
sweeps: 0.1 s), else to 1 µs (Waymo's stamps run up to 0.15 % fast: e.g. 0.099858 s).

:meth:`TimeGrid.resample` moves each sample from its stamp ``t_i`` to its grid time ``t_{k_i}``
by interpolation, never by snapping: linear between the track's two valid samples around the
grid time (positions, velocities, extents), along the shorter arc for angles (headings); at the
ends of a track's samples, the line through its two nearest valid samples (a lone sample stays
as it is). A grid step is valid for a track exactly when the track's sample at its stamp is
(a missing step stays invalid), so a track keeps its number of samples; a track moving at
constant velocity comes out exactly on the grid.

Sizes: a scene has at most :data:`MAX_STEPS` grid steps, :data:`MAX_TRACKS` tracks and
:data:`MAX_TRACK_STEPS` track-steps (tracks × steps), checked before anything of that size is allocated, so a corrupt stamp (a last
stamp of 1e5 s at 0.1 s steps) is an error naming the file, not gigabytes of memory.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from racbf.errors import RacbfError
from racbf.geometry import wrap_angle

SPACING_TOLERANCE = 0.25  # a spacing may be off a whole number of steps by this share of a step
END_TOLERANCE = 0.01  # steps the rounding of dt may move the grid's end off the last stamp
WEIGHT_TOLERANCE = 1e-6  # steps: a grid time this close to a stamp takes the stamp's sample
MAX_STEPS = 100_000  # grid steps of one scene (2.8 h at 10 Hz)
MAX_TRACKS = 50_000  # tracks of one scene (Waymo's largest have a few hundred)
MAX_TRACK_STEPS = 20_000_000  # tracks x steps of one scene (e.g. 2,000 tracks for 1 h at 10 Hz)


@dataclass(frozen=True)
class TimeGrid:
    """The uniform grid of a file's ``K`` stamps.

    Attributes:
        path: the file (named in errors).
        dt: grid step, s.
        stamps: ``[K]`` the stamps, s after the first.
        stamp: ``[T]`` index of the stamp of each grid step, -1 for a missing step.
    """

    path: str
    dt: float
    stamps: np.ndarray
    stamp: np.ndarray

    @property
    def num_steps(self) -> int:
        """T, the number of grid steps."""
        return int(self.stamp.shape[0])

    @property
    def num_stamps(self) -> int:
        """K, the number of stamps."""
        return int(self.stamps.shape[0])

    def resample(
        self, values: np.ndarray, valid: np.ndarray, angles: Sequence[int] = ()
    ) -> tuple[np.ndarray, np.ndarray]:
        """Samples at the stamps -> samples at the grid times (module docstring).

        Args:
            values: ``[A, K, C]`` samples of A tracks at the K stamps (any value where invalid).
            valid: ``[A, K]`` bool, observed samples.
            angles: the columns of ``values`` that are angles, rad (interpolated along the
                shorter arc; a grid time on a stamp keeps the recorded value).

        Returns:
            ``[A, T, C]`` resampled values (0 where invalid) and valid ``[A, T]``.
        """
        values = np.asarray(values, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool)
        num_tracks, num_stamps = valid.shape
        check_scene_size(self.path, num_tracks, self.num_steps)
        steps = np.flatnonzero(self.stamp >= 0)
        i = self.stamp[steps]
        out = np.zeros((num_tracks, self.num_steps, values.shape[2]))
        ok = np.zeros((num_tracks, self.num_steps), dtype=bool)
        ok[:, steps] = valid[:, i]
        if num_stamps == 1:
            out[:, steps] = values[:, i]
            return np.where(ok[..., None], out, 0.0), ok
        t = steps * self.dt
        last = num_stamps - 1
        around = np.clip(np.searchsorted(self.stamps, t, side="right") - 1, 0, last - 1)
        # the pair around t, then the pairs after and before the step's own stamp (extrapolated)
        pairs = [(around, around + 1), (np.minimum(i, last - 1), np.minimum(i, last - 1) + 1)]
        pairs.append((np.maximum(i, 1) - 1, np.maximum(i, 1)))
        moved = values[:, i].copy()  # a lone sample stays as it is
        done = np.zeros((num_tracks, steps.size), dtype=bool)
        for lo, hi in pairs:
            use = valid[:, lo] & valid[:, hi] & ~done
            moved = np.where(use[..., None], self._along(values, t, lo, hi, angles), moved)
            done |= use
        out[:, steps] = moved
        return np.where(ok[..., None], out, 0.0), ok

    def _along(
        self, values: np.ndarray, t: np.ndarray, lo: np.ndarray, hi: np.ndarray, angles
    ) -> np.ndarray:
        """``[A, M, C]`` the line through the samples at stamps ``lo [M]`` and ``hi [M]``
        (``lo < hi``), at the times ``t [M]``; exactly a sample where t is on its stamp."""
        span = self.stamps[hi] - self.stamps[lo]
        w = (t - self.stamps[lo]) / span
        w[np.abs(t - self.stamps[lo]) < WEIGHT_TOLERANCE * self.dt] = 0.0
        w[np.abs(t - self.stamps[hi]) < WEIGHT_TOLERANCE * self.dt] = 1.0
        a, b = values[:, lo], values[:, hi]
        step = b - a
        for c in angles:
            step[..., c] = wrap_angle(step[..., c])  # the shorter arc
        line = a + w[None, :, None] * step
        return np.where((w == 1.0)[None, :, None], b, line)  # a + (b - a) is b up to rounding

    def scatter(
        self,
        track: np.ndarray,
        stamp: np.ndarray,
        values: np.ndarray,
        num_tracks: int,
        angles: Sequence[int] = (),
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rows (track ``[R]``, stamp index ``[R]``, values ``[R, C]``) -> :meth:`resample`'d
        ``[A, T, C]`` and valid ``[A, T]`` (the size is checked before anything is allocated)."""
        check_scene_size(self.path, num_tracks, max(self.num_steps, self.num_stamps))
        values = np.asarray(values, dtype=np.float64)
        dense = np.zeros((num_tracks, self.num_stamps, values.shape[1]))
        valid = np.zeros((num_tracks, self.num_stamps), dtype=bool)
        dense[track, stamp] = values
        valid[track, stamp] = True
        return self.resample(dense, valid, angles)


def time_grid(path: str, stamps_s: np.ndarray, what: str = "timestamps") -> TimeGrid:
    """The :class:`TimeGrid` of sorted unique stamps ``stamps_s [K]`` (s; module docstring).

    Raises:
        RacbfError: stamps not increasing, a spacing off every whole number of steps, or more
            than :data:`MAX_STEPS` steps (the message names ``path`` and ``what``).
    """
    stamps = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
    relative = stamps - stamps[0] if stamps.size else stamps
    if stamps.shape[0] < 2:
        return TimeGrid(path, 0.1, relative, np.arange(stamps.shape[0]))
    spacing = np.diff(stamps)
    if np.any(spacing <= 0):
        raise RacbfError(f"{path}: {what} are not increasing")
    nominal = float(np.median(spacing))
    ratio = spacing / nominal
    steps = np.round(ratio)
    off = np.abs(ratio - steps) > SPACING_TOLERANCE
    if off.any():
        k = int(np.argmax(off))
        raise RacbfError(
            f"{path}: {what} are not on a regular grid: spacing {spacing[k]:g} s at "
            f"{stamps[k + 1]:g} s is not within {100 * SPACING_TOLERANCE:g} % of a whole number "
            f"of {nominal:g} s steps"
        )
    total = float(steps.sum())
    if total + 1 > MAX_STEPS:
        raise RacbfError(
            f"{path}: {what} span {relative[-1]:g} s, {total + 1:.0f} steps of {nominal:g} s; "
            f"a scene has at most {MAX_STEPS} steps"
        )
    dt = float(relative[-1]) / total
    # 1 ms (else 1 µs) when that moves the grid's end by at most END_TOLERANCE of a step
    dt = round(dt, 3) if total * abs(dt - round(dt, 3)) <= END_TOLERANCE * dt else round(dt, 6)
    stamp = np.full(int(total) + 1, -1, dtype=np.int64)
    stamp[np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)] = np.arange(len(stamps))
    return TimeGrid(path, float(dt), relative, stamp)


def check_scene_size(path: str, num_tracks: int, num_steps: int) -> None:
    """Raise a RacbfError naming ``path`` when a scene of ``num_tracks`` tracks and
    ``num_steps`` steps would exceed :data:`MAX_STEPS`, :data:`MAX_TRACKS` or
    :data:`MAX_TRACK_STEPS`."""
    if num_steps > MAX_STEPS:
        raise RacbfError(f"{path}: {num_steps} time steps; a scene has at most {MAX_STEPS}")
    if num_tracks > MAX_TRACKS:
        raise RacbfError(f"{path}: {num_tracks} tracks; a scene has at most {MAX_TRACKS}")
    if num_tracks * num_steps > MAX_TRACK_STEPS:
        raise RacbfError(
            f"{path}: {num_tracks} tracks x {num_steps} steps; a scene has at most "
            f"{MAX_TRACK_STEPS} track-steps"
        )
