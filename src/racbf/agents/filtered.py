"""The filtered ego (paper Sec. V-C): the RA-CBF safety filter (eq. 9) around the desired input.

One policy for every method of Table 1: ``none`` (u_des unfiltered, clipped to the input box),
``worst_case`` (eq. 6), ``even_split`` (γ ≡ 0) and ``learned`` (γ from a trained run).
Every filtered mode also gets the road-boundary rows of :mod:`racbf.control.road` from the
observed scene's map (in the same QP, also when no neighbour is near), their backup flow straight or along the
ego's route, whichever leaves more room.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from racbf.agents.base import EgoObservation, PolicyOutput
from racbf.control.filter import FilterConfig, SafetyFilter
from racbf.control.road import (
    RoadRows,
    backup_arcs,
    boundary_segments,
    road_rows,
    segment_joints,
)
from racbf.data.scene import SceneMap
from racbf.learn.annotate import GammaPredictor


@lru_cache(maxsize=4)
def load_predictor(model_dir: str) -> GammaPredictor:
    """The trained γ of a run directory (cached: rollouts of one worker share it)."""
    return GammaPredictor.from_run(model_dir)


class FilteredEgo:
    """The safety filter of one mode around the desired input.

    With a learned γ, γ(ego, x) against every neighbour is evaluated in one batched call every
    ``gamma_every`` steps (1, the default: every control step; a neighbour seen for the first
    time is scored at once) and held in between.
    """

    def __init__(
        self, config: FilterConfig, model_dir: str | None = None, gamma_every: int = 1
    ) -> None:
        self.filter = SafetyFilter(config)
        self.predictor = (
            load_predictor(model_dir) if config.mode == "learned" and model_dir else None
        )
        if config.mode == "learned" and self.predictor is None:
            raise ValueError("the 'learned' filter needs a trained model directory")
        self.gamma_every = max(1, gamma_every)
        self._held: dict[str, float] = {}
        self._segments: tuple[SceneMap | None, np.ndarray, np.ndarray] | None = None

    def segments(self, scene_map: SceneMap | None) -> np.ndarray:
        """The drivable area's boundary segments ``[S, 2, 2]`` (computed once per map)."""
        return self._boundary(scene_map)[0]

    def _boundary(self, scene_map: SceneMap | None) -> tuple[np.ndarray, np.ndarray]:
        """The boundary segments ``[S, 2, 2]`` and their joints ``[S, 2]``, once per map."""
        if self._segments is None or self._segments[0] is not scene_map:
            segments = boundary_segments(scene_map)
            self._segments = (scene_map, segments, segment_joints(segments))
        return self._segments[1], self._segments[2]

    def gamma(self, obs: EgoObservation) -> torch.Tensor:
        """γ(ego, x) against each neighbour ``[1, N]`` from the learned model."""
        assert self.predictor is not None
        fresh = obs.step % self.gamma_every == 0
        todo = [n for n in obs.neighbour_ids if fresh or n not in self._held]
        if todo:
            ids = obs.scene.agent_ids
            j_idx = np.array([ids.index(n) for n in todo])
            i_idx = np.full(len(j_idx), ids.index(obs.scene.ego_id))
            gamma_i, _ = self.predictor.predict(
                obs.scene, np.full(len(j_idx), obs.step), i_idx, j_idx
            )
            self._held.update(zip(todo, gamma_i.tolist(), strict=True))
        values = [self._held[n] for n in obs.neighbour_ids]
        return torch.tensor(values, dtype=torch.float64).unsqueeze(0)

    def _road_only(self, obs: EgoObservation, u_des: torch.Tensor, road: RoadRows) -> PolicyOutput:
        """No neighbour: the QP with the road rows only (one masked placeholder slot)."""
        ego = torch.as_tensor(obs.ego_state, dtype=torch.float64).unsqueeze(0)
        extent = torch.as_tensor(obs.ego_extent, dtype=torch.float64).unsqueeze(0)
        learned = self.filter.config.mode == "learned"
        result = self.filter(
            ego,
            extent,
            ego.unsqueeze(1),
            extent.unsqueeze(1),
            torch.zeros(1, 1, dtype=torch.bool),
            u_des,
            torch.zeros(1, 1, dtype=torch.float64) if learned else None,
            road,
        )
        assert result.road_slack is not None
        return PolicyOutput(u=result.u[0].numpy(), slack=float(result.road_slack.sum()))

    def __call__(self, obs: EgoObservation) -> PolicyOutput:
        u_des = torch.as_tensor(obs.desired_input, dtype=torch.float64).unsqueeze(0)
        n = len(obs.neighbour_ids)
        cfg = self.filter.config
        road = None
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
        if n == 0 and road is None:
            bounds = self.filter.config.bounds
            u = torch.minimum(torch.maximum(u_des, bounds.lower(u_des)), bounds.upper(u_des))
            return PolicyOutput(u=u[0].numpy())
        gamma = self.gamma(obs) if self.predictor is not None and n > 0 else None
        if n == 0:  # the road rows alone: one masked placeholder neighbour
            assert road is not None
            return self._road_only(obs, u_des, road)
        result = self.filter(
            torch.as_tensor(obs.ego_state, dtype=torch.float64).unsqueeze(0),
            torch.as_tensor(obs.ego_extent, dtype=torch.float64).unsqueeze(0),
            torch.as_tensor(obs.neighbour_states, dtype=torch.float64).unsqueeze(0),
            torch.as_tensor(obs.neighbour_extents, dtype=torch.float64).unsqueeze(0),
            torch.ones(1, n, dtype=torch.bool),
            u_des,
            gamma,
            road,
        )
        unconstrained = cfg.mode == "none"
        road_slack = 0.0 if result.road_slack is None else float(result.road_slack.sum())
        return PolicyOutput(
            u=result.u[0].numpy(),
            slack=0.0 if unconstrained else float(result.slack.sum()) + road_slack,
            gamma=None if gamma is None else gamma[0].numpy(),
        )


@dataclass(frozen=True)
class FilteredPolicyFactory:
    """Picklable recipe for :class:`FilteredEgo`, built inside each (Ray) worker."""

    config: FilterConfig
    model_dir: str | None = None
    gamma_every: int = 1

    def __call__(self) -> FilteredEgo:
        return FilteredEgo(self.config, self.model_dir, self.gamma_every)
