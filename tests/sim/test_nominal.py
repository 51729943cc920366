"""The human-like desired input (pure pursuit + IDM + 1 m/s²) against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.agents import route_kernel
from racbf.agents.nominal import (
    NominalConfig,
    Route,
    _clip,
    desired_speed,
    idm_acceleration,
    nominal_input,
    pure_pursuit_yaw_rate,
)

CAR = np.array([4.5, 2.0])
NONE4, NONE2 = np.zeros((0, 4)), np.zeros((0, 2))


def straight(length: float = 300.0, limit: float = 15.0) -> Route:
    x = np.arange(0.0, length + 1.0, 1.0)
    return Route(np.column_stack([x, np.zeros_like(x)]), np.full(len(x), limit))


def circle(radius: float, limit: float = 30.0) -> Route:
    phi = np.linspace(0.0, 2 * np.pi * 0.9, 800)
    pts = radius * np.column_stack([np.sin(phi), 1.0 - np.cos(phi)])  # starts at 0, heading +x
    return Route(pts, np.full(len(pts), limit))


def test_route_projection_of_an_l_shape():
    route = Route(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), np.full(3, 10.0))
    s, lateral, heading = route.project(np.array([[4.0, 1.5], [11.0, 6.0], [-3.0, -2.0]]))
    np.testing.assert_allclose(s, [4.0, 16.0, 0.0])
    np.testing.assert_allclose(lateral, [1.5, -1.0, -np.hypot(3.0, 2.0)])
    np.testing.assert_allclose(heading, [0.0, np.pi / 2, 0.0])


def test_pure_pursuit_on_a_circle_gives_v_over_r():
    # the look-ahead point lies on the circle, so κ = 2 sin α / ℓ is exactly 1 / R
    for radius, v in [(20.0, 8.0), (50.0, 15.0)]:
        omega = pure_pursuit_yaw_rate(
            np.array([0.0, 0.0, v, 0.0]), circle(radius), 0.0, NominalConfig()
        )
        assert omega == pytest.approx(v / radius, rel=0.01)


def test_pure_pursuit_steers_back_to_the_route():
    config = NominalConfig()
    left_of_route = pure_pursuit_yaw_rate(
        np.array([10.0, 1.0, 10.0, 0.0]), straight(), 10.0, config
    )
    assert left_of_route < 0.0  # +y is left: turn right, toward the route


def test_free_road_idm_plus_extra_acceleration():
    cfg = NominalConfig()
    # v = v0: IDM gives 0, so u_des = +1 m/s²
    u = nominal_input(np.array([0.0, 0.0, 15.0, 0.0]), CAR, NONE4, NONE2, straight(), 0.1, cfg)
    assert u == pytest.approx([1.0, 0.0], abs=1e-9)
    # v = v0 / 2: a_max (1 − 2⁻⁴) + 1
    u = nominal_input(np.array([0.0, 0.0, 7.5, 0.0]), CAR, NONE4, NONE2, straight(), 0.1, cfg)
    assert u[0] == pytest.approx(3.0 * (1 - 0.5**4) + 1.0)


def test_idm_interaction_term_closed_form():
    cfg = NominalConfig()
    v, v_lead, gap = 10.0, 8.0, 30.0
    lead = np.array([[gap + CAR[0], 0.0, v_lead, 0.0]])  # bumper gap = centre distance − L
    u = nominal_input(np.array([0.0, 0.0, v, 0.0]), CAR, lead, CAR[None], straight(), 0.1, cfg)
    s_star = 2.0 + v * 1.5 + v * (v - v_lead) / (2 * np.sqrt(3.0 * 3.0))
    expected = 3.0 * (1 - (v / 15.0) ** 4 - (s_star / gap) ** 2) + 1.0
    assert u[0] == pytest.approx(expected)


def test_agents_outside_the_corridor_are_not_leaders():
    cfg = NominalConfig()
    beside = np.array([[20.0, 4.0, 0.0, 0.0]])  # next lane: |lateral| 4 > 1 + 1 + 0.3
    behind = np.array([[-20.0, 0.0, 0.0, 0.0]])
    ego = np.array([0.0, 0.0, 15.0, 0.0])
    for other in (beside, behind):
        u = nominal_input(ego, CAR, other, CAR[None], straight(), 0.1, cfg)
        assert u[0] == pytest.approx(1.0)


def test_braking_is_clipped_and_never_reverses():
    cfg = NominalConfig()
    stopped = np.array([[10.0 + CAR[0], 0.0, 0.0, 0.0]])
    u = nominal_input(
        np.array([0.0, 0.0, 15.0, 0.0]), CAR, stopped, CAR[None], straight(), 0.1, cfg
    )
    assert u[0] == pytest.approx(cfg.bounds.accel[0])
    # creeping at 0.5 m/s against a car 0.5 m ahead: the driver stops (a = −v/dt), plus 1
    touching = np.array([[0.5 + CAR[0], 0.0, 0.0, 0.0]])
    u = nominal_input(
        np.array([0.0, 0.0, 0.5, 0.0]), CAR, touching, CAR[None], straight(), 0.1, cfg
    )
    assert u[0] == pytest.approx(-0.5 / 0.1 + 1.0)


def test_curve_speed_limit():
    cfg = NominalConfig()
    radius = 10.0
    route = circle(radius)
    mid = route.length / 2
    # on the arc: min(limit, √(a_lat R), 0.9 ω_max R) = √30
    assert desired_speed(route, mid, cfg) == pytest.approx(np.sqrt(3.0 * radius), rel=0.02)
    # 40 m before a curve the driver may still go faster: √(v_c² + 2 b d)
    x = np.arange(0.0, 41.0, 1.0)
    before = np.column_stack([x - 40.0, np.zeros_like(x)])
    joined = Route(np.vstack([before[:-1], route.points]), np.full(len(x) - 1 + 800, 30.0))
    assert desired_speed(joined, 0.0, cfg) == pytest.approx(
        np.sqrt(30.0 + 2 * 3.0 * 40.0), rel=0.05
    )


def _reference_u_des(state, extent, others, other_extents, route, dt, cfg):
    """u_des from the numpy route functions (Route.project, Route.point_at, the masked
    preview): the definitions the compiled paths of nominal_input must reproduce."""
    s_ego = float(route.project(state[None, :2])[0][0])
    x, y, v, theta = state
    target = route.point_at(s_ego + max(cfg.lookahead_min, cfg.lookahead_time * abs(v)))
    dx, dy = target[0] - x, target[1] - y
    omega = float(v * 2.0 * np.sin(np.arctan2(dy, dx) - theta) / max(float(np.hypot(dx, dy)), 1e-3))
    arc = route.arc_length
    ahead = (arc >= s_ego) & (arc <= s_ego + cfg.preview_distance)
    if ahead.any():
        kappa = np.maximum(route.curvature[ahead], 1e-6)
        cap = np.minimum.reduce(
            [
                route.speed_limits[ahead],
                np.sqrt(cfg.lateral_accel_max / kappa),
                0.9 * cfg.bounds.yaw_rate[1] / kappa,
            ]
        )
        v0 = float(np.sqrt(cap**2 + 2.0 * cfg.decel_comfort * (arc[ahead] - s_ego)).min())
    else:
        v0 = float(np.interp(s_ego, arc, route.speed_limits))
    leader = None
    if len(others):
        s, lateral, heading = route.project(others[:, :2])
        rel = others[:, 3] - heading
        half_l, half_w = 0.5 * other_extents[:, 0], 0.5 * other_extents[:, 1]
        across = np.abs(half_l * np.sin(rel)) + np.abs(half_w * np.cos(rel))
        along = np.abs(half_l * np.cos(rel)) + np.abs(half_w * np.sin(rel))
        gap = s - s_ego
        inside = (
            (gap > 0.0)
            & (gap < cfg.leader_range)
            & (np.abs(lateral) < 0.5 * extent[1] + across + cfg.corridor_margin)
        )
        if inside.any():
            k = np.flatnonzero(inside)[np.argmin(gap[inside])]
            leader = (
                float(gap[k] - 0.5 * extent[0] - along[k]),
                float(others[k, 2] * np.cos(rel[k])),
            )
    accel = max(idm_acceleration(float(v), v0, leader, cfg), -max(float(v), 0.0) / dt)
    lo = (cfg.bounds.accel[0], cfg.bounds.yaw_rate[0])
    hi = (cfg.bounds.accel[1], cfg.bounds.yaw_rate[1])
    return np.clip(np.array([accel + cfg.extra_accel, omega]), lo, hi)


def test_nominal_input_is_the_numpy_route_definition_bit_for_bit():
    # winding routes with curves and uneven speed limits, traffic around and on the route,
    # the ego before, on and past the route's ends; preview windows that hold no point
    rng = np.random.default_rng(11)
    cfg = NominalConfig()
    checked = 0
    for _ in range(150):
        count = int(rng.integers(2, 60))
        step = rng.uniform(0.3, 8.0, count)[:, None]
        heading = np.cumsum(rng.normal(0.0, 0.15, count))
        pts = np.cumsum(step * np.column_stack((np.cos(heading), np.sin(heading))), axis=0)
        route = Route(pts, rng.uniform(5.0, 30.0, count))
        for _ in range(5):
            s = rng.uniform(-20.0, route.length + 20.0)
            base = route.point_at(s) + rng.normal(0.0, 1.5, 2)
            state = np.array([*base, rng.uniform(-1.0, 25.0), rng.uniform(-np.pi, np.pi)])
            n = int(rng.integers(0, 10))
            others = np.column_stack(
                (
                    np.array([route.point_at(t) for t in rng.uniform(s - 30, s + 90, n)]).reshape(
                        n, 2
                    )
                    + rng.normal(0.0, 2.0, (n, 2)),
                    rng.uniform(0.0, 20.0, n),
                    rng.uniform(-np.pi, np.pi, n),
                )
            )
            extents = np.column_stack((rng.uniform(0.5, 12.0, n), rng.uniform(0.5, 3.0, n)))
            got = nominal_input(state, CAR, others, extents, route, 0.1, cfg)
            want = _reference_u_des(state, CAR, others, extents, route, 0.1, cfg)
            assert got.tobytes() == want.tobytes()
            checked += 1
    assert checked == 750


def test_compiled_point_at_is_numpy_interpolation():
    rng = np.random.default_rng(5)
    for _ in range(50):
        pts = np.cumsum(rng.normal(size=(int(rng.integers(2, 30)), 2)) + [1.0, 0.0], axis=0)
        route = Route(pts, np.ones(len(pts)))
        arc = route.arc_length
        # inside, before, past the end and exactly at the knots
        for s in [*rng.uniform(-5.0, route.length + 5.0, 20), *arc, arc[-1] + 1e-9, -0.0]:
            got = route_kernel.point_at(route.points, arc, float(s))
            want = (np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1]))
            assert np.array(got).tobytes() == np.array(want).tobytes()


def test_scalar_clip_is_numpys_clip_for_finite_non_zero_bounds():
    values = (-0.0, 0.0, 5e-324, -9.0, 9.0, np.pi / 4, -np.pi / 4, 12.0, np.inf, -np.inf, np.nan)
    for lo, hi in ((-9.0, 9.0), (-np.pi / 4, np.pi / 4), (5e-324, 1.0), (-3.0, -1.0)):
        for value in values + tuple(np.random.default_rng(0).normal(0.0, 10.0, 200)):
            want = np.clip(np.array([value]), lo, hi)
            assert np.array([_clip(float(value), lo, hi)]).tobytes() == want.tobytes()
