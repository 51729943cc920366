"""Closed-loop comparison of the four filters (paper Sec. V-C, Table 1).

Every method faces the same scenarios (fixed by seed). The ego's desired input is the human-like
driver plus 1 m/s² (:mod:`racbf.control.nominal`); the controller filters it with the RA-CBF
QP (eq. 9) against every neighbour: ``none`` (unfiltered), ``worst_case`` (eq. 6), ``even_split``
(γ ≡ 0) and ``learned`` (γ from a trained run).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from racbf.control.filter import MODES, FilterConfig, SafetyFilter
from racbf.data.scene import Scene
from racbf.sim.metrics import aggregate_metrics, rollout_metrics
from racbf.sim.rollout import EGO_ID, EgoObservation, RolloutConfig, RolloutResult, run_scenarios
from racbf.sim.scenarios import ScenarioSpec

DT = 0.1
HORIZON_S = 10
EVAL_WEIGHTS = (1.0, 1e6)  # (acceleration, yaw rate) weights of the filter's QP cost


@lru_cache(maxsize=4)
def _predictor(model_dir: str):
    from racbf.learn.annotate import GammaPredictor

    return GammaPredictor.from_run(model_dir)


class FilteredEgo:
    """The ego's controller: the safety filter of one mode around the desired input.

    With a learned γ, γ(ego, x) against each neighbour is re-evaluated every ``gamma_every``
    steps (a neighbour seen for the first time is scored at once) and held in between: the
    network costs far more than the filter, and γ changes on the scale of seconds.
    """

    def __init__(self, config: FilterConfig, model_dir: str | None = None,
                 gamma_every: int = 1) -> None:
        self.filter = SafetyFilter(config)
        self.predictor = _predictor(model_dir) if config.mode == "learned" else None
        self.gamma_every = max(1, gamma_every)
        self._held: dict[str, float] = {}

    def gamma(self, obs: EgoObservation) -> torch.Tensor:
        """γ(ego, x) against each neighbour ``[1, N]`` from the learned model."""
        fresh = obs.step % self.gamma_every == 0
        todo = [n for n in obs.neighbour_ids if fresh or n not in self._held]
        if todo:
            ids = obs.scene.agent_ids
            j_idx = np.array([ids.index(n) for n in todo])
            i_idx = np.full(len(j_idx), ids.index(EGO_ID))
            gamma_i, _ = self.predictor.predict(obs.scene, np.full(len(j_idx), obs.step), i_idx,
                                                j_idx)
            self._held.update(zip(todo, gamma_i.tolist()))
        values = [self._held[n] for n in obs.neighbour_ids]
        return torch.tensor(values, dtype=torch.float64).unsqueeze(0)

    def __call__(self, obs: EgoObservation) -> tuple[np.ndarray, dict]:
        u_des = torch.as_tensor(obs.desired_input, dtype=torch.float64).unsqueeze(0)
        n = len(obs.neighbour_ids)
        if n == 0:
            bounds = self.filter.config.bounds
            u = torch.minimum(torch.maximum(u_des, bounds.lower(u_des)), bounds.upper(u_des))
            return u[0].numpy(), {"slack": 0.0}
        gamma = self.gamma(obs) if self.predictor is not None else None
        result = self.filter(
            torch.as_tensor(obs.ego_state, dtype=torch.float64).unsqueeze(0),
            torch.as_tensor(obs.ego_extent, dtype=torch.float64).unsqueeze(0),
            torch.as_tensor(obs.neighbour_states, dtype=torch.float64).unsqueeze(0),
            torch.as_tensor(obs.neighbour_extents, dtype=torch.float64).unsqueeze(0),
            torch.ones(1, n, dtype=torch.bool), u_des, gamma)
        unconstrained = self.filter.config.mode == "none"
        info = {"slack": 0.0 if unconstrained else float(result.slack.sum())}
        if gamma is not None:
            info["gamma"] = gamma[0].numpy()
        return result.u[0].numpy(), info


@dataclass(frozen=True)
class ControllerFactory:
    """Picklable recipe for :class:`FilteredEgo`, built inside each (Ray) worker."""

    config: FilterConfig
    model_dir: str | None = None
    gamma_every: int = 1

    def __call__(self) -> FilteredEgo:
        return FilteredEgo(self.config, self.model_dir, self.gamma_every)


@dataclass(frozen=True)
class EvaluationConfig:
    """What ``racbf evaluate`` runs.

    Attributes:
        methods: filters to compare (default: all of :data:`racbf.control.filter.MODES`).
        workers: parallel rollouts (Ray when > 1); ray_address: an existing Ray cluster.
        seed: seeds the controllers; scenario sets carry their own seeds.
        neighbour_radius: neighbours within this distance get a constraint, m.
        others: logged scenes only — ``"idm"`` (reactive) or ``"replay"``.
        gamma_every: re-evaluate the learned γ every this many steps (5 = 2 Hz, the rate of
            nuScenes keyframes the paper learned from); 1 = every step.
        filter: base filter settings; each method sets its ``mode``. The default weighs
            yaw-rate deviations 10⁶ × acceleration deviations in ‖u − u_des‖²_W, so the ego brakes
            rather than swerves: with the paper's unweighted cost the filter steers (∂h/∂θ is
            about 20× ∂h/∂v under the straight-line backup flow) and leaves the road; see
            ``bench/experiments/filter_weights.py`` for the measured comparison.
    """

    methods: tuple[str, ...] = MODES
    workers: int = 1
    ray_address: str | None = None
    seed: int = 0
    neighbour_radius: float = 30.0
    others: str = "idm"
    gamma_every: int = 5
    filter: FilterConfig = field(default_factory=lambda: FilterConfig(input_weights=EVAL_WEIGHTS))


def evaluate_methods(scenarios: Sequence[ScenarioSpec | Scene], model_dir: str | None,
                     config: EvaluationConfig = EvaluationConfig(),
                     progress: bool = True) -> dict[str, list[RolloutResult]]:
    """Roll out every scenario under every method; ``learned`` needs ``model_dir``."""
    from dataclasses import replace

    if "learned" in config.methods and model_dir is None:
        raise ValueError("the 'learned' method needs a trained model (--model RUN)")
    rollout_config = RolloutConfig(neighbour_radius=config.neighbour_radius, dt=DT,
                                   duration_s=HORIZON_S)
    results = {}
    for method in config.methods:
        factory = ControllerFactory(replace(config.filter, mode=method),
                                    None if model_dir is None else str(model_dir),
                                    config.gamma_every)
        if progress:
            print(f"closed loop: {method} ({len(scenarios)} scenarios)", flush=True)
        results[method] = run_scenarios(scenarios, factory, workers=config.workers,
                                        ray_address=config.ray_address, seed=config.seed,
                                        others=config.others, config=rollout_config,
                                        progress=progress)
    return results


def closed_loop_summary(results: dict[str, list[RolloutResult]],
                        validation: dict[str, float] | None) -> dict:
    """The ``closed_loop.json`` dict: per method the metric keys plus the model's validation
    constraint violation (None for ``none``, which has no constraint)."""
    methods = {}
    for method, rollouts in results.items():
        metrics = aggregate_metrics(rollouts)
        metrics["validation_constraint_violation"] = (validation or {}).get(method)
        methods[method] = metrics
    num = len(next(iter(results.values()))) if results else 0
    return {"scenarios": num, "dt": DT, "horizon_s": HORIZON_S, "methods": methods}


def write_scenario_csv(results: dict[str, list[RolloutResult]], path: Path) -> None:
    """One row per (method, scenario) with the per-rollout metrics."""
    keys = ("collision_rate", "off_road_fraction", "distance_covered", "mean_slack",
            "mean_intervention")
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(("method", "scenario_id", "kind", "collided", "collision_time",
                         "collision_with") + keys[1:])
        for method, rollouts in results.items():
            for r in rollouts:
                m = rollout_metrics(r)
                writer.writerow((method, r.scenario_id, r.kind, int(r.collided),
                                 "" if r.collision_time is None else f"{r.collision_time:.1f}",
                                 r.collision_with or "") + tuple(f"{m[k]:.4f}" for k in keys[1:]))


def write_closed_loop(summary: dict, out_dir: Path) -> None:
    """``closed_loop.json`` (non-finite values as null) and ``closed_loop.md`` (Table 1)."""
    from racbf.viz.report import table1_markdown

    clean = json_safe(summary)
    (out_dir / "closed_loop.json").write_text(json.dumps(clean, indent=2, allow_nan=False))
    (out_dir / "closed_loop.md").write_text(table1_markdown(clean))


def json_safe(obj):
    """A copy with NaN/inf floats replaced by None and numpy scalars by Python ones."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def pick_animations(results: dict[str, list[RolloutResult]], count: int = 3) -> list[tuple[str,
                                                                                          int]]:
    """(method, scenario index) of rollouts worth animating: the first collision under
    ``none``, the same scenario under the other methods where present, then other scenes."""
    picks: list[tuple[str, int]] = []
    crashed = [k for k, r in enumerate(results.get("none", [])) if r.collided]
    if crashed:
        picks.append(("none", crashed[0]))
        for method in ("learned", "even_split", "worst_case"):
            if method in results and len(picks) < count:
                picks.append((method, crashed[0]))
    for method, rollouts in results.items():
        for k in range(len(rollouts)):
            if len(picks) >= count:
                return picks
            if (method, k) not in picks:
                picks.append((method, k))
    return picks
