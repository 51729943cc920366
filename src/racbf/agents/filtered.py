"""The filtered ego (paper Sec. V-C): the RA-CBF safety filter (eq. 9) around the desired input.

One policy for every method of Table 1: ``none`` (u_des unfiltered, clipped to the input box),
``worst_case`` (eq. 6), ``even_split`` (γ ≡ 0) and ``learned`` (γ from a trained run).
Every filtered mode also gets the road-boundary rows of :mod:`racbf.control.road` from the
observed scene's map (in the same QP, also when no neighbour is near), their backup flow straight or along the
ego's route, whichever leaves more room.

Each neighbour turning faster than ``FilterConfig.chord_min_rate`` also gets the row of its
*chord neighbour* (:mod:`racbf.agents.prediction`): the same car heading along the chord of the
arc it would drive over the barrier's horizon at its observed yaw rate, beside the paper's
straight (tangent) idle flow.

The ego's input box is the filter's 𝒰 with the acceleration floor raised to
:func:`racbf.dynamics.brake_floor` (−v/dt): like every driver of the traffic and the nominal
driver, the filtered ego brakes to a stop and does not reverse. Without it the unicycle of
eq. 10 rolls backwards under a ≤ −v/dt, and the worst case, braking at −9 m/s² away from a
neighbour it must assume will come at it, backed across a simulated intersection at −4.5 m/s.
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
import torch

from racbf.agents.base import EgoObservation, PolicyOutput
from racbf.agents.prediction import with_chord_neighbours, yaw_rates
from racbf.agents.timing import StageTimer
from racbf.constraints import InputBounds, bounded_gamma
from racbf.control.filter import FilterConfig, SafetyFilter
from racbf.control.road import (
    RoadRows,
    backup_arcs,
    boundary_segments,
    road_rows,
    segment_joints,
)
from racbf.data.scene import SceneMap
from racbf.dynamics import brake_floor
from racbf.learn.annotate import SceneGamma
from racbf.learn.deploy import load_gamma_model


@lru_cache(maxsize=4)
def shared_scene_gamma(model_dir: str) -> SceneGamma:
    """``SceneGamma(load_gamma_model(model_dir))``, cached: rollouts of one worker share it."""
    return SceneGamma(load_gamma_model(model_dir))


#: drivable areas whose boundary :func:`road_boundary` keeps
BOUNDARIES_KEPT = 16
_boundaries: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()


def road_boundary(scene_map: SceneMap | None) -> tuple[np.ndarray, np.ndarray]:
    """The boundary segments ``[S, 2, 2]`` of a map's drivable area and their joints
    ``[S, 2]`` (:func:`~racbf.control.road.boundary_segments`,
    :func:`~racbf.control.road.segment_joints`), kept for the last :data:`BOUNDARIES_KEPT`
    drivable areas by their polygons' float64 bytes (the windows of one recording share
    their map's, a union of milliseconds). The arrays are shared: read them only."""
    digest = hashlib.blake2b(digest_size=16)
    for polygon in scene_map.drivable_areas if scene_map is not None else ():
        array = np.ascontiguousarray(polygon, dtype=np.float64)
        digest.update(np.array(array.shape, dtype=np.int64).tobytes())
        digest.update(array.tobytes())
    key = digest.digest()
    if key in _boundaries:
        _boundaries.move_to_end(key)
        return _boundaries[key]
    segments = boundary_segments(scene_map)
    _boundaries[key] = (segments, segment_joints(segments))
    while len(_boundaries) > BOUNDARIES_KEPT:
        _boundaries.popitem(last=False)
    return _boundaries[key]


class FilteredEgo:
    """The safety filter of one mode around the desired input.

    With a learned γ, γ(ego, x) against every neighbour is evaluated in one batched call every
    ``gamma_every`` steps (1, the default: every control step; a neighbour seen for the first
    time is scored at once) and held in between.

    ``timer`` (None by default): a :class:`~racbf.agents.timing.StageTimer` that gets the
    stages of each call (road rows, γ, neighbour prediction, filter).
    """

    timer: StageTimer | None = None

    def __init__(
        self, config: FilterConfig, model_dir: str | None = None, gamma_every: int = 1
    ) -> None:
        self.predictor = (
            shared_scene_gamma(model_dir) if config.mode == "learned" and model_dir else None
        )
        if config.mode == "learned" and self.predictor is None:
            raise ValueError("the 'learned' filter needs a trained model directory")
        if self.predictor is not None:  # the model's own bound of γ
            config = replace(config, gamma_bound=self.predictor.config.model.gamma_bound)
        self.filter = SafetyFilter(config)
        self.gamma_every = max(1, gamma_every)
        self._held: dict[str, float] = {}
        self._segments: tuple[SceneMap | None, np.ndarray, np.ndarray] | None = None
        self._raised: tuple[str, SafetyFilter] | None = None

    def segments(self, scene_map: SceneMap | None) -> np.ndarray:
        """The drivable area's boundary segments ``[S, 2, 2]`` (computed once per map)."""
        return self._boundary(scene_map)[0]

    def _boundary(self, scene_map: SceneMap | None) -> tuple[np.ndarray, np.ndarray]:
        """The boundary segments ``[S, 2, 2]`` and their joints ``[S, 2]``, once per map."""
        if self._segments is None or self._segments[0] is not scene_map:
            self._segments = (scene_map, *road_boundary(scene_map))
        return self._segments[1], self._segments[2]

    def gamma(self, obs: EgoObservation) -> np.ndarray:
        """γ(ego, x) against each neighbour ``[1, N]`` (float64) from the learned model."""
        assert self.predictor is not None
        fresh = obs.step % self.gamma_every == 0
        todo = [n for n in obs.neighbour_ids if fresh or n not in self._held]
        if todo:
            ids = obs.scene.agent_ids
            j_idx = np.array([ids.index(n) for n in todo])
            i_idx = np.full(len(j_idx), ids.index(obs.scene.ego_id))
            gamma_i, _ = self.predictor(obs.scene, np.full(len(j_idx), obs.step), i_idx, j_idx)
            self._held.update(zip(todo, gamma_i.tolist(), strict=True))
        values = [self._held[n] for n in obs.neighbour_ids]
        return np.array(values, dtype=np.float64)[None]

    def ego_filter(self, obs: EgoObservation) -> SafetyFilter:
        """The filter with the ego's box this step: 𝒰 with a ≥ brake_floor (module docstring)."""
        bounds = self.filter.config.bounds
        floor = max(bounds.accel[0], min(brake_floor(obs.ego_state[2], obs.dt), bounds.accel[1]))
        if floor <= bounds.accel[0]:
            return self.filter
        key = float(floor).hex()
        if self._raised is None or self._raised[0] != key:  # the same floor: a car at rest
            box = InputBounds(accel=(floor, bounds.accel[1]), yaw_rate=bounds.yaw_rate)
            self._raised = (key, SafetyFilter(self.filter.config.with_bounds(box)))
        return self._raised[1]

    def _neighbours(
        self, obs: EgoObservation, gamma: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The neighbours' states ``[N', 4]``, extents ``[N', 2]`` and γ ``[1, N']``: the
        observed ones, then the chord neighbours of the turning ones (each with its car's γ)."""
        cfg = self.filter.config
        states, extents = obs.neighbour_states, obs.neighbour_extents
        if not cfg.chord_neighbours or len(obs.neighbour_ids) == 0:
            return states, extents, gamma
        # clipped to the box 𝒰_j the unicycle model allows (logged headings jitter: a pedestrian's
        # read up to 15 rad/s on an AV2 log)
        rates = _clip(yaw_rates(obs.scene, obs.step, obs.neighbour_ids), *cfg.other_bounds.yaw_rate)
        states, extents, source = with_chord_neighbours(
            states, extents, rates, cfg.barrier.horizon, cfg.chord_min_rate
        )
        if gamma is not None and source.size:
            gamma = np.concatenate((gamma, gamma[:, source]), 1)
        return states, extents, gamma

    def _road_only(
        self, obs: EgoObservation, u_des: np.ndarray, road: RoadRows, safety: SafetyFilter
    ) -> PolicyOutput:
        """No neighbour: the QP with the road rows only (one masked placeholder slot)."""
        ego = np.asarray(obs.ego_state, dtype=np.float64)[None]
        extent = np.asarray(obs.ego_extent, dtype=np.float64)[None]
        learned = safety.config.mode == "learned"
        result = safety(
            ego,
            extent,
            ego[:, None],
            extent[:, None],
            np.zeros((1, 1), dtype=bool),
            u_des,
            np.zeros((1, 1)) if learned else None,
            road,
        )
        assert result.road_slack is not None
        return PolicyOutput(u=result.u[0], slack=_total(result.road_slack))

    def __call__(self, obs: EgoObservation) -> PolicyOutput:
        """The filtered input (a, ω) for one observation, with the slack it needed and γ."""
        u_des = np.asarray(obs.desired_input, dtype=np.float64)[None]
        n = len(obs.neighbour_ids)
        safety = self.ego_filter(obs)
        cfg = safety.config
        road = None
        timer = self.timer
        if cfg.road.enabled and cfg.mode != "none" and obs.scene.map is not None:
            ego = np.asarray(obs.ego_state, dtype=float)[None]
            segments, joints = self._boundary(obs.scene.map)
            road = road_rows(
                ego,
                np.asarray(obs.ego_extent, dtype=float)[None],
                segments,
                cfg.road.alpha,
                cfg.barrier.horizon,
                cfg.road,
                backup_arcs(obs.route, ego, cfg.barrier.horizon, cfg.road),
                joints,
            )
        if timer is not None:
            timer.lap("road rows")
        if n == 0 and road is None:
            bounds = cfg.bounds
            lower = np.array((bounds.accel[0], bounds.yaw_rate[0]))
            upper = np.array((bounds.accel[1], bounds.yaw_rate[1]))
            return PolicyOutput(u=np.minimum(np.maximum(u_des[0], lower), upper))
        gamma = self.gamma(obs) if self.predictor is not None and n > 0 else None
        if timer is not None:
            timer.lap("γ")
        nbr_states, nbr_extents, nbr_gamma = self._neighbours(obs, gamma)
        if timer is not None:
            timer.lap("neighbour prediction")
        if n == 0:  # the road rows alone: one masked placeholder neighbour
            assert road is not None
            out = self._road_only(obs, u_des, road, safety)
            if timer is not None:
                timer.lap("filter")
            return out
        result = safety(
            np.asarray(obs.ego_state, dtype=np.float64)[None],
            np.asarray(obs.ego_extent, dtype=np.float64)[None],
            np.asarray(nbr_states, dtype=np.float64)[None],
            np.asarray(nbr_extents, dtype=np.float64)[None],
            np.ones((1, len(nbr_states)), dtype=bool),
            u_des,
            nbr_gamma,
            road,
        )
        if timer is not None:
            timer.lap("filter")
        if gamma is not None and cfg.gamma_bound == "even_share":  # the γ in force
            terms = result.rows.terms
            share = 0.5 * (cfg.alpha * terms.h[:, :n] + terms.lf_h[:, :n])
            gamma = bounded_gamma(gamma, share)
        unconstrained = cfg.mode == "none"
        road_slack = 0.0 if result.road_slack is None else _total(result.road_slack)
        return PolicyOutput(
            u=result.u[0],
            slack=0.0 if unconstrained else _total(result.slack) + road_slack,
            gamma=None if gamma is None else gamma[0],
        )


def _total(values: np.ndarray) -> float:
    """The sum of a filter result's slack values, summed as torch sums them (the order of
    the additions the recorded figures were made with).

    torch's sum starts from +0.0, so zeros alone sum to +0.0 and one finite non-zero value
    among zeros to that value, in any order of the additions: those (most steps) skip torch.
    """
    nonzero = np.flatnonzero(values)
    if len(nonzero) == 0:
        return 0.0
    if len(nonzero) == 1:
        value = float(values.flat[nonzero[0]])
        if math.isfinite(value):
            return value
    return float(torch.from_numpy(np.ascontiguousarray(values)).sum())


def _clip(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``np.clip(values, lo, hi)`` (the same bytes) in two ufunc calls where the bounds are
    finite and non-zero (np.maximum and np.minimum treat ±0 and NaN bounds otherwise)."""
    if lo and hi and math.isfinite(lo) and math.isfinite(hi):
        return np.minimum(np.maximum(values, lo), hi)
    return np.clip(values, lo, hi)


@dataclass(frozen=True)
class FilteredPolicyFactory:
    """Picklable recipe for :class:`FilteredEgo`, built inside each (Ray) worker."""

    config: FilterConfig
    model_dir: str | None = None
    gamma_every: int = 1

    def __call__(self) -> FilteredEgo:
        return FilteredEgo(self.config, self.model_dir, self.gamma_every)
