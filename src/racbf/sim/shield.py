"""A gymnasium shield: the RA-CBF filter between an agent and a highway-env env.

:class:`ShieldWrapper` wraps a highway-env env whose action type is ``ContinuousAction``
(throttle and steering; highway-v0, intersection-v1, ...: any env with a controlled vehicle and
``road.vehicles``; highway-env 1.12's merge-v0 and roundabout-v0 cannot be made with a
continuous action at all, their rewards test ``action in [0, 2]``). Each
``step(action)``:

1. maps the agent's normalised action in [−1, 1]² to (acceleration m/s², steering δ rad) as
   ``ContinuousAction`` does (clip, then a linear map onto its ``acceleration_range`` and
   ``steering_range``);
2. converts it to the unicycle input (a, ω) of eq. 10 with highway-env's kinematic bicycle
   (``Vehicle.step``): slip β = arctan(½ tan δ), ω = v sin β / (L/2);
3. filters (a, ω) with :class:`racbf.SafetyFilter` against the vehicles within
   ``neighbour_radius`` (states from their position, speed and heading, extents ``LENGTH`` ×
   ``WIDTH``, yaw rates from their last headings: turning cars get chord rows) and the road's
   edges (the drivable polygons of :func:`racbf.sim.road_geometry.scene_map_from_road`);
4. converts back (β = arcsin(ω (L/2) / v), δ = arctan(2 tan β), clipped to the ranges) and
   steps the env with that action.

Below ``LOW_SPEED`` steering cannot set ω (ω = v sin β / (L/2) → 0): the agent's steering is
kept there and only the acceleration is filtered. The filter's acceleration box is narrowed to
the action's range (the filter must not count on braking the car cannot do) and its control
step is the time one action is held, ⌊f_sim / f_policy⌋ / f_sim s (the brake floor −v/dt).
``info["racbf"]`` holds ``u_des`` and ``u`` ([2] a, ω), ``slack``, ``intervened`` and ``gamma``
(neighbour id → the ego's share γ_i; the id is the vehicle object's ``id()``, stable while it
lives).

The RA-CBF's rows hold for the continuous flow; the filter was designed and checked at the
paper's 10 Hz, and a slower loop holds each input too long for the rows (and the brake floor)
to mean much, so a policy frequency below ``MIN_POLICY_HZ`` is refused.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from highway_env import utils
from highway_env.envs.common.action import ContinuousAction, DiscreteAction

from racbf.agents.road import Road
from racbf.agents.safety import SafetyFilter
from racbf.constraints import InputBounds
from racbf.geometry import wrap_angle
from racbf.sim.road_geometry import scene_map_from_road

#: the lowest policy frequency the shield takes, Hz (the paper's control rate)
MIN_POLICY_HZ = 10.0
#: below this speed (m/s) the agent's steering is kept (ω cannot be set by steering)
LOW_SPEED = 0.5
#: the road's polygons are cut to this far (m) around the ego, and cut again when the ego is
#: within ``ROAD_MARGIN_M`` of the window's edge
ROAD_WINDOW_M = 400.0
ROAD_MARGIN_M = 150.0

__all__ = ["MIN_POLICY_HZ", "ShieldWrapper", "action_to_input", "input_to_action"]


def action_to_input(
    action: np.ndarray, speed: float, action_type: ContinuousAction, length: float
) -> tuple[np.ndarray, float]:
    """The unicycle input (a m/s², ω rad/s) ``[2]`` of a normalised action ``[2]`` for a car
    of ``length`` m at ``speed`` m/s, and its steering angle δ, rad."""
    clipped = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    accel = float(utils.lmap(clipped[0], [-1, 1], action_type.acceleration_range))
    steering = float(utils.lmap(clipped[1], [-1, 1], action_type.steering_range))
    beta = math.atan(0.5 * math.tan(steering))
    return np.array([accel, speed * math.sin(beta) / (0.5 * length)]), steering


def input_to_action(
    u: np.ndarray, speed: float, steering: float, action_type: ContinuousAction, length: float
) -> np.ndarray:
    """The normalised action ``[2]`` that applies ``u [2]`` (a, ω) to a car of ``length`` m at
    ``speed`` m/s; below :data:`LOW_SPEED` the steering ``steering`` (rad) is kept."""
    lo, hi = action_type.steering_range
    if abs(speed) >= LOW_SPEED:
        sin_beta = float(np.clip(u[1] * 0.5 * length / speed, -1.0, 1.0))
        steering = math.atan(2.0 * math.tan(math.asin(sin_beta)))
    steering = float(np.clip(steering, lo, hi))
    accel = float(np.clip(u[0], *action_type.acceleration_range))
    return np.array(
        [
            utils.lmap(accel, action_type.acceleration_range, [-1, 1]),
            utils.lmap(steering, action_type.steering_range, [-1, 1]),
        ]
    )


class ShieldWrapper(gymnasium.Wrapper):
    """``ShieldWrapper(env, filter)``: ``env.step(action)`` through the safety filter (module
    docstring). ``filter`` defaults to the even split ``racbf.SafetyFilter()``; vehicles
    farther than ``neighbour_radius`` m from the ego are not filtered against; ``road=False``
    leaves the road's edges out. ValueError for an env it cannot shield."""

    def __init__(
        self,
        env: gymnasium.Env,
        filter: SafetyFilter | None = None,
        *,
        neighbour_radius: float = 50.0,
        road: bool = True,
    ) -> None:
        super().__init__(env)
        base: Any = env.unwrapped  # a highway-env AbstractEnv
        action_type = getattr(base, "action_type", None)
        if not isinstance(action_type, ContinuousAction) or isinstance(action_type, DiscreteAction):
            raise ValueError(  # noqa: TRY004 - the env's configuration, not an argument's type
                "ShieldWrapper needs a highway-env env with action type ContinuousAction, got "
                f"{type(action_type).__name__}"
            )
        if not (action_type.longitudinal and action_type.lateral):
            raise ValueError("ShieldWrapper needs ContinuousAction with both throttle and steering")
        hz = float(base.config["policy_frequency"])
        if not hz >= MIN_POLICY_HZ:
            raise ValueError(
                f"policy_frequency {hz:g} Hz is too low for the RA-CBF shield: it needs at least "
                f"{MIN_POLICY_HZ:g} Hz"
            )
        frames = int(base.config["simulation_frequency"] // base.config["policy_frequency"])
        if frames < 1:
            raise ValueError(
                f"simulation_frequency {base.config['simulation_frequency']:g} Hz is below the "
                f"policy_frequency {hz:g} Hz"
            )
        if not neighbour_radius > 0:
            raise ValueError("neighbour_radius must be > 0 (m)")
        self.hold = frames / float(base.config["simulation_frequency"])  # s one action is held
        chosen = filter if filter is not None else SafetyFilter()
        bounds = chosen.config.bounds
        accel = action_type.acceleration_range
        box = InputBounds(
            accel=(max(bounds.accel[0], accel[0]), min(bounds.accel[1], accel[1])),
            yaw_rate=bounds.yaw_rate,
        )
        self.filter = chosen.with_settings(dt=self.hold, bounds=box)
        self.neighbour_radius = float(neighbour_radius)
        self.use_road = road
        self._road: tuple[np.ndarray, Road] | None = None
        self._headings: dict[int, float] = {}

    def reset(self, **kwargs: Any):
        self._road, self._headings = None, {}
        return self.env.reset(**kwargs)

    def road(self) -> Road:
        """The drivable area around the ego (cut again once the ego nears its edge)."""
        base: Any = self.env.unwrapped
        at = np.asarray(base.vehicle.position, dtype=np.float64)
        if self._road is None or np.abs(at - self._road[0]).max() > ROAD_WINDOW_M - ROAD_MARGIN_M:
            window = np.concatenate((at - ROAD_WINDOW_M, at + ROAD_WINDOW_M))
            self._road = (at, Road(scene_map_from_road(base.road.network, window)))
        return self._road[1]

    def shield(self, action: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """The shielded action ``[2]`` for ``action`` and the ``info["racbf"]`` entries."""
        base: Any = self.env.unwrapped
        ego = base.vehicle
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,) or not np.isfinite(action).all():
            raise ValueError(f"action must be 2 finite numbers (throttle, steering), got {action}")
        action_type = base.action_type
        speed = float(ego.speed)
        u_des, steering = action_to_input(action, speed, action_type, ego.LENGTH)
        here = np.asarray(ego.position, dtype=np.float64)
        near = [
            v
            for v in base.road.vehicles
            if v is not ego and np.hypot(*(np.asarray(v.position) - here)) <= self.neighbour_radius
        ]
        states = np.array([[*v.position, v.speed, v.heading] for v in near]).reshape(-1, 4)
        extents = np.array([[v.LENGTH, v.WIDTH] for v in near]).reshape(-1, 2)
        rates = np.array(
            [wrap_angle(v.heading - self._headings.get(id(v), v.heading)) / self.hold for v in near]
        )
        self._headings = {id(v): float(v.heading) for v in base.road.vehicles}
        out = self.filter.step(
            np.array([*here, speed, ego.heading]),
            np.array([ego.LENGTH, ego.WIDTH]),
            states,
            extents,
            u_des,
            others_yaw_rate=rates,
            road=self.road() if self.use_road else None,
        )
        shielded = input_to_action(out.u, speed, steering, action_type, ego.LENGTH)
        info = {
            "u_des": u_des,
            "u": out.u,
            "slack": out.slack,
            "intervened": out.intervened,
            "gamma": {id(v): float(g) for v, g in zip(near, out.gamma, strict=True)},
        }
        return shielded, info

    def step(self, action: np.ndarray):
        shielded, racbf_info = self.shield(action)
        obs, reward, terminated, truncated, info = self.env.step(shielded)
        info = dict(info)
        info["racbf"] = racbf_info
        return obs, reward, terminated, truncated, info
