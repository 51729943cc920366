"""The ego's desired input u_des: a human-like driver plus 1 m/s² (paper Sec. V-C).

The paper's ego follows k⁺_bits, the BITS traffic model (Xu et al. 2022) with 1 m/s² of extra
acceleration, so that its desired input is irresponsible and must be filtered. BITS (its trained
weights and code) is not public, so this module substitutes a classic human driver model:

- lateral: pure pursuit on the ego's planned route, ω = v·κ with κ = 2 sin α / ℓ, look-ahead
  ℓ = max(ℓ_min, t_ℓ·|v|);
- longitudinal: the Intelligent Driver Model (Treiber et al. 2000),
  a = a_max [1 − (v / v₀)^δ − (s* / s)²],  s* = s₀ + max(0, v T + v Δv / (2√(a_max b))),
  whose leader is the nearest agent ahead inside the route's corridor; the desired speed v₀
  is the route's speed limit, lowered ahead of curves (lateral acceleration and yaw-rate
  limits, previewed with comfortable braking b);
- the driver does not reverse, then the extra acceleration is added and u_des is clipped to
  the input box.

The driver does not yield to crossing or merging traffic before it enters its corridor, as a
human who misjudges a gap: with the extra acceleration this is what makes the unfiltered ego
collide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from racbf.agents import route_kernel
from racbf.agents.base import EgoObservation, PolicyOutput
from racbf.config import validate_finite
from racbf.constraints import InputBounds
from racbf.data.route import Route
from racbf.dynamics import brake_floor
from racbf.geometry import arctan2


@dataclass(frozen=True)
class NominalConfig:
    """Human-like driver parameters (IDM: Treiber et al. 2000; pure pursuit: Coulter 1992).

    Attributes:
        extra_accel: added to the driver's acceleration, m/s² (paper: k⁺_bits = k_bits + 1).
        accel_max: IDM maximum acceleration a_max, m/s².
        decel_comfort: IDM comfortable braking b, also used to preview curves, m/s².
        time_headway: IDM desired time gap T, s.
        min_gap: IDM jam distance s₀ (bumper to bumper), m.
        delta: IDM free-road exponent δ.
        lookahead_min: pure-pursuit minimum look-ahead ℓ_min, m.
        lookahead_time: pure-pursuit look-ahead time t_ℓ, s.
        lateral_accel_max: comfortable lateral acceleration in curves, m/s².
        preview_distance: how far ahead curves and speed limits are previewed, m.
        corridor_margin: extra half-width of the corridor in which an agent is a leader, m.
        leader_range: agents farther ahead along the route are ignored, m.
        bounds: the input box u_des is clipped to (the filter's default box).
    """

    extra_accel: float = 1.0
    accel_max: float = 3.0
    decel_comfort: float = 3.0
    time_headway: float = 1.5
    min_gap: float = 2.0
    delta: float = 4.0
    lookahead_min: float = 4.0
    lookahead_time: float = 0.6
    lateral_accel_max: float = 3.0
    preview_distance: float = 60.0
    corridor_margin: float = 0.3
    leader_range: float = 80.0
    bounds: InputBounds = field(default_factory=InputBounds)

    def __post_init__(self) -> None:
        validate_finite(self)


def project(route: Route, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`Route.project` of ``xy [N, 2]`` (s, lateral, heading ``[N]``; the same numbers)
    by the compiled kernel of :mod:`racbf.agents.route_kernel` for float64 routes."""
    points = route.points
    if points.dtype != np.float64 or len(xy) == 0:
        return route.project(xy)
    s, lateral, dx, dy = route_kernel.project_points(
        np.ascontiguousarray(points), route.arc_length, np.ascontiguousarray(xy, dtype=float)
    )
    return s, lateral, arctan2(dy, dx)


def pure_pursuit_yaw_rate(
    state: np.ndarray, route: Route, s_ego: float, config: NominalConfig
) -> float:
    """ω = v·2 sin α / ℓ toward the route point one look-ahead ahead of the ego's projection."""
    x, y, v, theta = state
    lookahead = max(config.lookahead_min, config.lookahead_time * abs(v))
    if route.points.dtype == np.float64:
        tx, ty = route_kernel.point_at(route.points, route.arc_length, s_ego + lookahead)
    else:
        tx, ty = route.point_at(s_ego + lookahead)
    dx, dy = tx - x, ty - y
    dist = max(float(np.hypot(dx, dy)), 1e-3)
    alpha = np.arctan2(dy, dx) - theta
    return float(v * 2.0 * np.sin(alpha) / dist)


def desired_speed(route: Route, s_ego: float, config: NominalConfig) -> float:
    """v₀: the speed that lets the driver meet every limit within the preview at braking b."""
    arc, cap_sq = _speed_caps(route, config)
    # sqrt is monotone and correctly rounded: the root of the least square is the least root
    if np.isnan(s_ego) or arc.dtype != np.float64 or cap_sq.dtype != np.float64:
        ahead = (arc >= s_ego) & (arc <= s_ego + config.preview_distance)
        if not ahead.any():
            return float(np.interp(s_ego, arc, route.speed_limits))
        reach_sq = (cap_sq[ahead] + 2.0 * config.decel_comfort * (arc[ahead] - s_ego)).min()
        return float(np.sqrt(reach_sq))
    found, reach_sq = route_kernel.preview_minimum(
        arc, cap_sq, s_ego, s_ego + config.preview_distance, 2.0 * config.decel_comfort
    )
    if not found:
        return float(np.interp(s_ego, arc, route.speed_limits))
    return float(np.sqrt(reach_sq))


_caps: list[tuple[Route, NominalConfig, np.ndarray, np.ndarray]] = []


def _speed_caps(route: Route, config: NominalConfig) -> tuple[np.ndarray, np.ndarray]:
    """The route's arc lengths ``[P]`` and the square of the speed cap at each point ``[P]``,
    m²/s²: the least of the speed limit and the curve's lateral-acceleration and yaw-rate
    limits. Kept for the last (route, config) asked for (a rollout asks for one)."""
    if _caps and _caps[0][0] is route and _caps[0][1] is config:
        return _caps[0][2], _caps[0][3]
    kappa = np.maximum(route.curvature, 1e-6)
    cap = np.minimum.reduce(
        [
            route.speed_limits,
            np.sqrt(config.lateral_accel_max / kappa),
            0.9 * config.bounds.yaw_rate[1] / kappa,
        ]
    )
    _caps[:] = [(route, config, route.arc_length, cap**2)]
    return _caps[0][2], _caps[0][3]


def leader_gap(
    state: np.ndarray,
    extent: np.ndarray,
    s_ego: float,
    neighbour_states: np.ndarray,
    neighbour_extents: np.ndarray,
    route: Route,
    config: NominalConfig,
) -> tuple[float, float] | None:
    """(bumper gap m, speed along the route m/s) of the nearest agent ahead in the corridor."""
    if len(neighbour_states) == 0:
        return None
    s, lateral, heading = project(route, neighbour_states[:, :2])
    rel = neighbour_states[:, 3] - heading
    half_l, half_w = 0.5 * neighbour_extents[:, 0], 0.5 * neighbour_extents[:, 1]
    across = np.abs(half_l * np.sin(rel)) + np.abs(half_w * np.cos(rel))
    along = np.abs(half_l * np.cos(rel)) + np.abs(half_w * np.sin(rel))
    ahead = s - s_ego
    inside = (
        (ahead > 0.0)
        & (ahead < config.leader_range)
        & (np.abs(lateral) < 0.5 * extent[1] + across + config.corridor_margin)
    )
    if not inside.any():
        return None
    k = np.flatnonzero(inside)[np.argmin(ahead[inside])]
    gap = float(ahead[k] - 0.5 * extent[0] - along[k])
    return gap, float(neighbour_states[k, 2] * np.cos(rel[k]))


def idm_acceleration(
    v: float, v0: float, leader: tuple[float, float] | None, config: NominalConfig
) -> float:
    """IDM acceleration for speed ``v``, desired speed ``v0`` and leader (gap, speed)."""
    a_max, b = config.accel_max, config.decel_comfort
    acc = a_max * (1.0 - (max(v, 0.0) / max(v0, 0.1)) ** config.delta)
    if leader is not None:
        gap, v_lead = leader
        if gap <= 0.05:
            return config.bounds.accel[0]
        s_star = config.min_gap + max(
            0.0, v * config.time_headway + v * (v - v_lead) / (2.0 * np.sqrt(a_max * b))
        )
        acc -= a_max * (s_star / gap) ** 2
    return float(acc)


def idm_accelerations(
    v: np.ndarray,
    v0: np.ndarray,
    has_leader: np.ndarray,
    gap: np.ndarray,
    v_lead: np.ndarray,
    config: NominalConfig,
) -> np.ndarray:
    """:func:`idm_acceleration` of many drivers at once (the same numbers): speeds ``v [K]``,
    desired speeds ``v0 [K]``, and where ``has_leader [K]`` the leader's gap and speed ``[K]``."""
    return route_kernel.idm_many(
        np.asarray(v, dtype=np.float64),
        np.asarray(v0, dtype=np.float64),
        np.asarray(has_leader, dtype=np.bool_),
        np.asarray(gap, dtype=np.float64),
        np.asarray(v_lead, dtype=np.float64),
        *idm_parameters(config),
    )


def idm_parameters(config: NominalConfig) -> tuple[float, ...]:
    """The IDM parameters of :func:`racbf.agents.route_kernel.idm_many` (a_max, b, δ, s₀, T,
    the floor at a closed gap, and the square's exponent 2.0) from ``config``."""
    return (
        float(config.accel_max),
        float(config.decel_comfort),
        float(config.delta),
        float(config.min_gap),
        float(config.time_headway),
        float(config.bounds.accel[0]),
        2.0,
    )


def nominal_input(
    state: np.ndarray,
    extent: np.ndarray,
    neighbour_states: np.ndarray,
    neighbour_extents: np.ndarray,
    route: Route,
    dt: float,
    config: NominalConfig = NominalConfig(),
) -> np.ndarray:
    """u_des ``[2]`` = (IDM acceleration + extra, pure-pursuit yaw rate), clipped to the box.

    Args:
        state: ego ``[4]`` (x, y, v, θ); extent: ``[2]`` (length, width).
        neighbour_states: ``[N, 4]``; neighbour_extents: ``[N, 2]``.
        route: the ego's planned path; dt: control period, s (no reversing within one step).
    """
    if not _float64(route.points, state, extent, neighbour_states, neighbour_extents):
        s_ego = float(project(route, state[None, :2])[0][0])
        leader = leader_gap(
            state, extent, s_ego, neighbour_states, neighbour_extents, route, config
        )
    else:
        s_ego, leader = _ego_and_leader(
            state, extent, neighbour_states, neighbour_extents, route, config
        )
    omega = pure_pursuit_yaw_rate(state, route, s_ego, config)
    v0 = desired_speed(route, s_ego, config)
    accel = idm_acceleration(float(state[2]), v0, leader, config)
    accel = max(accel, brake_floor(state[2], dt))  # a human brakes to a stop, not beyond
    accel += config.extra_accel
    (a_lo, a_hi), (w_lo, w_hi) = config.bounds.accel, config.bounds.yaw_rate
    if not all(b and math.isfinite(b) for b in (a_lo, a_hi, w_lo, w_hi)):
        return np.clip(np.array([accel, omega]), (a_lo, w_lo), (a_hi, w_hi))
    return np.array([_clip(accel, a_lo, a_hi), _clip(omega, w_lo, w_hi)])


def _clip(value: float, lo: float, hi: float) -> float:
    """``np.clip(value, lo, hi)`` of one float for finite non-zero bounds (the same bits: a
    value equal to a bound has its bits; NaN stays NaN)."""
    return lo if value < lo else min(value, hi)


def _float64(*arrays: np.ndarray) -> bool:
    return all(a.dtype == np.float64 for a in arrays)


def _ego_and_leader(
    state: np.ndarray,
    extent: np.ndarray,
    neighbour_states: np.ndarray,
    neighbour_extents: np.ndarray,
    route: Route,
    config: NominalConfig,
) -> tuple[float, tuple[float, float] | None]:
    """The ego's arc length s and :func:`leader_gap` (the same numbers), the ego and its
    neighbours projected in one call of the compiled kernels (float64 arrays only)."""
    xy = np.concatenate((state[None, :2], neighbour_states[:, :2]))
    s, lateral, dx, dy = route_kernel.project_points(
        np.ascontiguousarray(route.points), route.arc_length, xy
    )
    s_ego = float(s[0])
    count = len(neighbour_states)
    if count == 0:
        return s_ego, None
    rel = neighbour_states[:, 3] - arctan2(dy[1:], dx[1:])
    has, gap, speed = route_kernel.nearest_leaders(
        1,
        np.zeros(count, np.int64),
        np.arange(count),
        s[1:],
        lateral[1:],
        np.sin(rel),
        np.cos(rel),
        s[:1],
        np.ascontiguousarray(extent)[None],
        neighbour_states,
        neighbour_extents,
        config.leader_range,
        config.corridor_margin,
    )
    return s_ego, (float(gap[0]), float(speed[0])) if has[0] else None


def follow_nominal(obs: EgoObservation) -> PolicyOutput:
    """The unfiltered policy: apply u_des as is."""
    return PolicyOutput(u=np.asarray(obs.desired_input, dtype=float))


@dataclass(frozen=True)
class NominalPolicyFactory:
    """Picklable factory of :func:`follow_nominal` for :func:`racbf.sim.rollout.run_scenarios`."""

    def __call__(self):
        return follow_nominal
