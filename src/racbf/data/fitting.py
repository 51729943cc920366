"""Sliding-window least-squares Bézier fits of recorded tracks (paper Sec. V, footnote 1).

The paper fits Bézier curves to position and yaw and differentiates them to get the state and
input of the unicycle model (eq. 10): x = [x, y, v, θ], u = [a, ω]. Here, for every sample t of
a contiguous valid segment, a Bézier curve of degree n is fitted by least squares to the W
samples of a window around t (the window slides inward at the segment's ends) and evaluated at
t together with its first two time derivatives:

    v = ṗ · [cos θ, sin θ]                    (signed: negative when reversing)
    a = dv/dt = p̈ · [cos θ, sin θ] + θ̇ ṗ · [-sin θ, cos θ]
    ω = θ̇

Because the fit is linear in the data, "fit then evaluate" is one weight vector per (window
length, position of t in the window); the weights come from the pseudo-inverse of the Bernstein
design matrix, computed once per window length, and all samples of all agents are processed in
one batched gather + multiply. Segments shorter than the window use a window equal to the
segment and a degree of at most ``length - 1`` (a single sample: v = a = ω = 0).

Yaw is unwrapped within each segment; with ``fold_yaw_flips`` a jump of more than 90° between
consecutive samples (no vehicle turns that fast in one step: these are box-orientation flips of
the annotator) is folded by π, and the segment keeps the branch most raw samples agree with.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from math import comb

import numpy as np

from racbf.config import validate_finite
from racbf.errors import RacbfError
from racbf.geometry import wrap_angle


@dataclass(frozen=True)
class FitConfig:
    """Bézier fit settings.

    Attributes:
        degree: Bézier degree n (3: constant jerk and constant yaw acceleration per window).
        window_s: sliding-window length, s (rounded to an odd number of samples, at least n + 1).
        fold_yaw_flips: fold jumps > 90° between consecutive yaw samples by π.
    """

    degree: int = 3
    window_s: float = 2.0
    fold_yaw_flips: bool = True

    def __post_init__(self) -> None:
        validate_finite(self)
        # degree 0 fits a constant per window: its derivatives, hence v, a and ω, are all 0
        # (RacbfError: the CLI builds this from its options and prints the one line)
        if isinstance(self.degree, bool) or self.degree < 1:
            raise RacbfError(f"FitConfig: degree must be ≥ 1, got {self.degree!r}")
        if not self.window_s > 0:
            raise RacbfError(f"FitConfig: window_s must be > 0 s, got {self.window_s!r}")

    def window_samples(self, dt: float) -> int:
        """Window length W in samples for step ``dt`` (odd, ≥ degree + 1)."""
        w = round(self.window_s / dt) + 1
        w = max(w, self.degree + 1)
        return w if w % 2 == 1 else w + 1


@dataclass(frozen=True)
class FittedTracks:
    """Result of :func:`fit_tracks`: ``states [A, T, 4]`` (x, y, v, θ), ``inputs [A, T, 2]``
    (a, ω); zeros where ``valid`` is False. θ is wrapped to [-π, π)."""

    states: np.ndarray
    inputs: np.ndarray


def bernstein(n: int, s: np.ndarray, deriv: int = 0) -> np.ndarray:
    """d^r/ds^r of the Bernstein basis of degree n at ``s [S]`` -> ``[S, n + 1]``."""
    s = np.asarray(s, dtype=np.float64)
    out = np.zeros((s.shape[0], n + 1))
    if deriv > n:
        return out
    m = n - deriv
    low = np.stack([comb(m, k) * s**k * (1.0 - s) ** (m - k) for k in range(m + 1)], axis=1)
    scale = float(np.prod(np.arange(n - deriv + 1, n + 1))) if deriv else 1.0
    # d^r B_{k,n} = n!/(n-r)! Σ_i (-1)^(r-i) C(r,i) B_{k-i, n-r}
    for i in range(deriv + 1):
        out[:, i : i + m + 1] += (-1.0) ** (deriv - i) * comb(deriv, i) * low
    return scale * out


@lru_cache(maxsize=64)
def window_weights(window: int, degree: int) -> np.ndarray:
    """Weights ``[3, W, W]``: ``w[r, k] @ y_window`` is the r-th derivative (per unit of the
    window parameter s ∈ [0, 1]) of the LS Bézier fit, evaluated at the window's k-th sample."""
    if window == 1:
        weights = np.zeros((3, 1, 1))
        weights[0, 0, 0] = 1.0
        return weights
    n = min(degree, window - 1)
    s = np.linspace(0.0, 1.0, window)
    pinv = np.linalg.pinv(bernstein(n, s))  # control points = pinv @ y   [n+1, W]
    return np.stack([bernstein(n, s, r) @ pinv for r in range(3)])


def segments(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contiguous True runs of ``valid [A, T]`` -> (agent, start, length), each ``[R]``."""
    padded = np.zeros((valid.shape[0], valid.shape[1] + 2), dtype=np.int8)
    padded[:, 1:-1] = valid
    edges = np.diff(padded, axis=1)
    agent, start = np.nonzero(edges == 1)
    _, stop = np.nonzero(edges == -1)
    return agent, start, stop - start


def unwrap_yaw(yaw: np.ndarray, valid: np.ndarray, fold_flips: bool = True) -> np.ndarray:
    """Unwrap ``yaw [A, T]`` along each valid segment (see module docstring) -> ``[A, T]``."""
    step = wrap_angle(np.diff(yaw, axis=1))
    if fold_flips:
        step = step - np.pi * np.round(step / np.pi)
    out = np.zeros_like(yaw, dtype=np.float64)
    for a, s, n in zip(*segments(valid), strict=True):
        seg = yaw[a, s] + np.concatenate(([0.0], np.cumsum(step[a, s : s + n - 1])))
        if fold_flips:
            flipped = np.abs(wrap_angle(seg - yaw[a, s : s + n])) > np.pi / 2
            if 2 * flipped.sum() > n:
                seg = seg + np.pi
        out[a, s : s + n] = seg
    return out


def _window_gather(valid: np.ndarray, window: int) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """For each window length in use: (flat sample index [N], flat window start [N], W)."""
    agent, start, length = segments(valid)
    t_count = valid.shape[1]
    groups: dict[int, tuple[list, list]] = {}
    for a, s, n in zip(agent, start, length, strict=True):
        w = min(window, int(n))
        local = np.arange(n)
        first = np.clip(local - (w - 1) // 2, 0, n - w)
        idx, begin = groups.setdefault(w, ([], []))
        idx.append(a * t_count + s + local)
        begin.append(a * t_count + s + first)
    return [(np.concatenate(i), np.concatenate(b), w) for w, (i, b) in groups.items()]


def fit_tracks(
    positions: np.ndarray,
    yaw: np.ndarray,
    valid: np.ndarray,
    dt: float,
    config: FitConfig = FitConfig(),
) -> FittedTracks:
    """Fit states and inputs (eq. 10) to raw tracks on a uniform time grid.

    Args:
        positions: ``[A, T, 2]`` observed (x, y), m (any value where invalid).
        yaw: ``[A, T]`` observed heading, rad (any branch).
        valid: ``[A, T]`` bool, observed samples; runs of True are fitted separately.
        dt: grid step, s.
        config: degree and window of the fit.
    """
    valid = np.asarray(valid, dtype=bool)
    a_count, t_count = valid.shape
    theta = unwrap_yaw(np.where(valid, yaw, 0.0), valid, config.fold_yaw_flips)
    data = np.concatenate([np.where(valid[..., None], positions, 0.0), theta[..., None]], -1)
    flat = data.reshape(a_count * t_count, 3)
    fit = np.zeros((3, a_count * t_count, 3))  # derivative order, sample, (x, y, θ)
    window = config.window_samples(dt)
    for idx, begin, w in _window_gather(valid, window):
        weights = window_weights(w, config.degree)  # [3, W, W]
        k = idx - begin
        samples = flat[begin[:, None] + np.arange(w)]  # [N, W, 3]
        span = max(w - 1, 1) * dt  # ds/dt = 1 / span
        for r in range(3):
            fit[r, idx] = np.einsum("nw,nwc->nc", weights[r][k], samples) / span**r
    return _to_unicycle(fit.reshape(3, a_count, t_count, 3), valid)


def _to_unicycle(fit: np.ndarray, valid: np.ndarray) -> FittedTracks:
    """Fitted (p, θ) and derivatives ``[3, A, T, 3]`` -> unicycle states and inputs."""
    (p, th), (dp, dth), (ddp, _) = ((f[..., :2], f[..., 2]) for f in fit)
    heading = np.stack([np.cos(th), np.sin(th)], axis=-1)
    normal = np.stack([-np.sin(th), np.cos(th)], axis=-1)
    v = (dp * heading).sum(-1)
    a = (ddp * heading).sum(-1) + dth * (dp * normal).sum(-1)
    states = np.concatenate([p, v[..., None], wrap_angle(th)[..., None]], axis=-1)
    inputs = np.stack([a, dth], axis=-1)
    mask = valid[..., None]
    return FittedTracks(np.where(mask, states, 0.0), np.where(mask, inputs, 0.0))
