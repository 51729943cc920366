"""Bézier fits against closed-form trajectories (racbf.data.fitting)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from racbf.data.fitting import FitConfig, bernstein, fit_tracks, window_weights, wrap_angle

DT = 0.1


def unicycle(accel, yaw_rate, v0, theta0, duration, sub=200):
    """Integrate eq. 10 on a fine grid; samples at DT -> (pos [T,2], v, θ, a, ω) each [T]."""
    steps = round(duration / DT)
    tt = np.linspace(0.0, steps * DT, steps * sub + 1)
    a, w = accel(tt), yaw_rate(tt)
    v = v0 + cumulative_trapezoid(a, tt, initial=0.0)
    th = theta0 + cumulative_trapezoid(w, tt, initial=0.0)
    x = cumulative_trapezoid(v * np.cos(th), tt, initial=0.0)
    y = cumulative_trapezoid(v * np.sin(th), tt, initial=0.0)
    pick = slice(None, None, sub)
    return np.stack([x, y], -1)[pick], v[pick], th[pick], a[pick], w[pick]


def test_bernstein_derivatives_match_finite_differences():
    s, h = np.linspace(0.05, 0.95, 9), 1e-6
    for n in (2, 3, 5):
        assert np.allclose(bernstein(n, s).sum(1), 1.0)
        for r in (1, 2):
            numeric = (bernstein(n, s + h, r - 1) - bernstein(n, s - h, r - 1)) / (2 * h)
            assert np.allclose(bernstein(n, s, r), numeric, atol=1e-5)


def test_window_weights_reproduce_a_cubic_exactly():
    w = 9
    s = np.linspace(0.0, 1.0, w)
    y = 2.0 - 3.0 * s + 0.5 * s**2 + 4.0 * s**3
    weights = window_weights(w, 3)
    assert np.allclose(weights[0] @ y, y)
    assert np.allclose(weights[1] @ y, -3.0 + s + 12.0 * s**2)
    assert np.allclose(weights[2] @ y, 1.0 + 24.0 * s)


def test_noise_free_manoeuvre_recovers_v_a_omega():
    pos, v, th, a, w = unicycle(
        lambda t: 1.5 * np.sin(2 * np.pi * t / 8),
        lambda t: 0.25 * np.cos(2 * np.pi * t / 6),
        v0=6.0,
        theta0=2.8,
        duration=12.0,
    )
    fit = fit_tracks(pos[None], wrap_angle(th)[None], np.ones((1, len(v)), bool), DT)
    inner = slice(10, -10)  # a full centred window; at the ends the fit is one-sided
    assert np.abs(fit.states[0, :, :2] - pos).max() < 0.02
    assert np.abs(fit.states[0, inner, 2] - v[inner]).max() < 0.02
    assert np.abs(fit.states[0, :, 2] - v).max() < 0.2
    assert np.abs(wrap_angle(fit.states[0, :, 3] - th)).max() < 0.005
    assert np.abs(fit.inputs[0, inner, 0] - a[inner]).max() < 0.2
    assert np.abs(fit.inputs[0, :, 0] - a).max() < 1.0
    assert np.abs(fit.inputs[0, :, 1] - w).max() < 0.03


def test_noisy_manoeuvre_rmse():
    rng = np.random.default_rng(0)
    pos, v, th, a, w = unicycle(
        lambda t: 2.0 * np.sin(2 * np.pi * t / 10),
        lambda t: 0.3 * np.sin(2 * np.pi * t / 5),
        v0=3.0,
        theta0=0.2,
        duration=15.0,
    )
    noisy = pos + rng.normal(0, 0.05, pos.shape)
    yaw = th + rng.normal(0, 0.02, th.shape)
    fit = fit_tracks(noisy[None], yaw[None], np.ones((1, len(v)), bool), DT)

    def rmse(error: np.ndarray) -> float:
        return float(np.sqrt(np.mean(error**2)))

    assert rmse(fit.states[0, :, 2] - v) < 0.1
    assert rmse(fit.inputs[0, :, 0] - a) < 0.3
    assert rmse(fit.inputs[0, :, 1] - w) < 0.05
    assert rmse(fit.states[0, :, :2] - pos) < 0.05  # smoother than the 0.07 m raw noise


def test_reversing_gives_negative_speed():
    t = np.arange(60) * DT
    heading = 0.4
    pos = np.stack([-2.0 * t * np.cos(heading), -2.0 * t * np.sin(heading)], -1)
    fit = fit_tracks(pos[None], np.full((1, 60), heading), np.ones((1, 60), bool), DT)
    assert np.allclose(fit.states[0, :, 2], -2.0, atol=1e-6)
    assert np.allclose(fit.inputs[0], 0.0, atol=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_parked_car_with_jitter_and_yaw_flips_is_still(seed):
    rng = np.random.default_rng(seed)
    n = 150
    pos = np.array([105.0, -40.0]) + rng.normal(0, 0.05, (n, 2))
    yaw = 1.2 + rng.normal(0, 0.02, n)
    yaw[rng.random(n) < 0.15] += np.pi  # box-orientation flips of the annotator
    fit = fit_tracks(pos[None], wrap_angle(yaw)[None], np.ones((1, n), bool), DT)
    speed = np.abs(fit.states[0, :, 2])
    assert np.median(speed) < 0.08
    assert speed.max() < 0.5
    assert np.abs(wrap_angle(fit.states[0, :, 3] - 1.2)).max() < 0.05
    assert np.abs(fit.inputs[0, :, 1]).max() < 0.2


def test_yaw_crossing_pi_is_unwrapped():
    pos, v, th, _, _ = unicycle(lambda t: 0 * t, lambda t: 0.5 + 0 * t, 5.0, 3.0, 5.0)
    fit = fit_tracks(pos[None], wrap_angle(th)[None], np.ones((1, len(v)), bool), DT)
    assert np.allclose(fit.inputs[0, :, 1], 0.5, atol=1e-3)
    assert np.abs(wrap_angle(fit.states[0, :, 3] - th)).max() < 1e-3
    assert np.all(fit.states[0, :, 3] >= -np.pi) and np.all(fit.states[0, :, 3] < np.pi)


def test_gaps_and_short_segments_are_fitted_separately():
    t = np.arange(80) * DT
    pos = np.stack([3.0 * t, np.zeros_like(t)], -1)
    pos[40:] += [50.0, 0.0]  # the track jumps across the gap: must not become a velocity
    valid = np.ones(80, bool)
    valid[35:40] = False
    valid[60] = False
    valid[62:79] = False  # segments: 0-34, 40-59, 61 alone, 79 alone
    fit = fit_tracks(pos[None], np.zeros((1, 80)), valid[None], DT)
    v = fit.states[0, :, 2]
    assert np.allclose(v[:35], 3.0, atol=1e-6) and np.allclose(v[40:60], 3.0, atol=1e-6)
    assert np.all(fit.states[0, ~valid] == 0) and np.all(fit.inputs[0, ~valid] == 0)
    assert v[61] == 0.0 and v[79] == 0.0  # single samples: no motion can be seen
    assert np.allclose(fit.states[0, 61, :2], pos[61])


def test_two_sample_segment_is_a_finite_difference():
    pos = np.array([[[0.0, 0.0], [0.3, 0.4]]])
    fit = fit_tracks(pos, np.full((1, 2), np.arctan2(0.4, 0.3)), np.ones((1, 2), bool), DT)
    assert np.allclose(fit.states[0, :, 2], 5.0)


def test_window_samples_is_odd_and_covers_the_degree():
    assert FitConfig().window_samples(0.1) == 21
    assert FitConfig(window_s=0.5).window_samples(0.5) == 5
    assert FitConfig(degree=5, window_s=0.1).window_samples(0.1) % 2 == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"degree": 0}, "FitConfig: degree must be ≥ 1, got 0"),
        ({"degree": -2}, "FitConfig: degree must be ≥ 1, got -2"),
        ({"window_s": 0.0}, "FitConfig: window_s must be > 0 s, got 0.0"),
        ({"window_s": float("nan")}, "FitConfig: 'window_s': must be a finite number, got nan"),
        ({"window_s": float("inf")}, "FitConfig: 'window_s': must be a finite number, got inf"),
    ],
)
def test_bad_fit_configs_are_refused(kwargs, message):
    from racbf.errors import RacbfError

    with pytest.raises(RacbfError) as err:
        FitConfig(**kwargs)
    assert str(err.value) == message


def test_degree_one_is_the_smallest_fit_that_moves():
    # degree 0 would fit a constant per window: v ≡ 0 for this car at 5 m/s; degree 1 fits it
    t = np.arange(30) * DT
    pos = np.stack([5.0 * t, np.zeros_like(t)], -1)[None]
    fit = fit_tracks(pos, np.zeros((1, 30)), np.ones((1, 30), bool), DT, FitConfig(degree=1))
    assert np.allclose(fit.states[0, :, 2], 5.0)
