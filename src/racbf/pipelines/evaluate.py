"""``racbf evaluate``: the closed-loop comparison of the four filters (paper Sec. V-C, Table 1).

Every method faces the same scenarios (fixed by seed). The ego's desired input is the human-like
driver plus 1 m/s² (:mod:`racbf.agents.nominal`); the filtered ego
(:mod:`racbf.agents.filtered`) filters it with the RA-CBF QP (eq. 9) against every neighbour:
``none`` (unfiltered), ``worst_case`` (eq. 6), ``even_split`` (γ ≡ 0) and ``learned`` (γ from a
trained run). Metrics are the registry :data:`racbf.sim.metrics.TABLE1`.

Outputs of :func:`write_evaluation`: ``closed_loop.json``, ``closed_loop.md``,
``scenarios.csv``, ``animations/*.gif`` and ``config.yaml`` (the full
:class:`EvaluationConfig`, readable by ``racbf evaluate --config``).
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from racbf import atomic
from racbf.agents.filtered import FilteredPolicyFactory, load_predictor
from racbf.agents.nominal import NominalConfig
from racbf.config import config_to_yaml, validate_finite
from racbf.control.filter import MODES, FilterConfig
from racbf.data.scene import Scene
from racbf.errors import RacbfError
from racbf.sim.metrics import METRIC_KEYS, aggregate_metrics, rollout_metrics
from racbf.sim.rollout import RolloutConfig, RolloutResult, run_scenarios
from racbf.sim.scenarios import ScenarioSpec
from racbf.viz.animation import animate_rollout
from racbf.viz.report import table1_markdown

DT = 0.1  # control period of the closed loop, s (10 Hz)
HORIZON_S = 10  # closed-loop horizon, s
EVAL_WEIGHTS = (1.0, 1e6)  # (acceleration, yaw rate) weights of the filter's QP cost (see below)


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
        nominal: the human-like driver of u_des.
        gifs: rollouts animated.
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
    nominal: NominalConfig = field(default_factory=NominalConfig)
    gifs: int = 3

    def __post_init__(self) -> None:
        validate_finite(self)
        unknown = sorted(set(self.methods) - set(MODES))
        if not self.methods or unknown:
            raise ValueError(
                f"methods: unknown {unknown}; choose from {', '.join(MODES)}"
                if unknown
                else "methods: choose at least one method"
            )
        if self.workers < 1 or self.gamma_every < 1 or self.gifs < 0:
            raise ValueError("workers and gamma_every must be ≥ 1, gifs ≥ 0")
        if self.others not in ("idm", "replay"):
            raise ValueError(f"others must be 'idm' or 'replay', got {self.others!r}")
        if not self.neighbour_radius > 0:
            raise ValueError("neighbour_radius must be > 0")


def evaluate_methods(
    scenarios: Sequence[ScenarioSpec | Scene],
    model_dir: str | None,
    config: EvaluationConfig = EvaluationConfig(),
    progress: bool = True,
) -> dict[str, list[RolloutResult]]:
    """Roll out every scenario under every method; ``learned`` needs ``model_dir``."""
    if "learned" in config.methods and model_dir is None:
        raise ValueError("the 'learned' method needs a trained model (--model RUN)")
    rollout_config = RolloutConfig(
        neighbour_radius=config.neighbour_radius, dt=DT, duration_s=HORIZON_S
    )
    results = {}
    for method in config.methods:
        factory = FilteredPolicyFactory(
            replace(config.filter, mode=method),
            None if model_dir is None else str(model_dir),
            config.gamma_every,
        )
        if progress:
            print(f"closed loop: {method} ({len(scenarios)} scenarios)", flush=True)
        results[method] = run_scenarios(
            scenarios,
            factory,
            workers=config.workers,
            ray_address=config.ray_address,
            seed=config.seed,
            others=config.others,
            config=rollout_config,
            nominal=config.nominal,
            progress=progress,
        )
    return results


def closed_loop_summary(
    results: dict[str, list[RolloutResult]], validation: dict[str, float] | None
) -> dict:
    """The ``closed_loop.json`` dict: per method the metric keys plus the model's validation
    constraint violation (None for ``none``, which has no constraint)."""
    methods = {}
    for method, rollouts in results.items():
        metrics: dict[str, float | None] = {**aggregate_metrics(rollouts)}
        metrics["validation_constraint_violation"] = (validation or {}).get(method)
        methods[method] = metrics
    num = len(next(iter(results.values()))) if results else 0
    return {"scenarios": num, "dt": DT, "horizon_s": HORIZON_S, "methods": methods}


def write_scenario_csv(results: dict[str, list[RolloutResult]], path: Path) -> None:
    """One row per (method, scenario) with the per-rollout metrics."""
    keys = METRIC_KEYS
    with atomic.output_file(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(
            ("method", "scenario_id", "kind", "collided", "collision_time", "collision_with")
            + keys[1:]
        )
        for method, rollouts in results.items():
            for r in rollouts:
                m = rollout_metrics(r)
                writer.writerow(
                    (
                        method,
                        r.scenario_id,
                        r.kind,
                        int(r.collided),
                        "" if r.collision_time is None else f"{r.collision_time:.1f}",
                        r.collision_with or "",
                    )
                    + tuple(f"{m[k]:.4f}" for k in keys[1:])
                )


def write_closed_loop(summary: dict, out_dir: Path) -> None:
    """``closed_loop.json`` (non-finite values as null) and ``closed_loop.md`` (Table 1)."""
    clean = atomic.json_safe(summary)
    atomic.write_json(out_dir / "closed_loop.json", clean)
    atomic.write_text(out_dir / "closed_loop.md", table1_markdown(clean))


def pick_animations(
    results: dict[str, list[RolloutResult]], count: int = 3
) -> list[tuple[str, int]]:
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


@dataclass(frozen=True)
class EvaluationResult:
    """What :func:`evaluate` returns.

    Attributes:
        summary: the ``closed_loop.json`` content (metrics per method).
        results: the rollouts per method, in scenario order.
        config: the configuration that ran.
        seconds: wall time of the rollouts, s.
    """

    summary: dict
    results: dict[str, list[RolloutResult]]
    config: EvaluationConfig
    seconds: float


def load_validation(model_dir: Path | str | None) -> dict | None:
    """``validation_constraint_violation`` from ``RUN/metrics.json`` (None without a model)."""
    if model_dir is None:
        return None
    path = Path(model_dir) / "metrics.json"
    try:
        return json.loads(path.read_text())["validation_constraint_violation"]
    except FileNotFoundError:
        raise RacbfError(f"{path}: missing (is {model_dir} a `racbf train` run?)") from None
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise RacbfError(f"{path}: no 'validation_constraint_violation' ({err})") from None


def scenario_set(source: str, path: str | None, count: int, seed: int) -> list:
    """Simulated scenario specs, or logged scenes (at most ``count``, in the source's order)
    whose ego is one of their agents."""
    if count < 1:
        raise RacbfError(f"--scenarios must be at least 1, got {count}")
    if source == "sim":
        from racbf.sim.scenarios import make_scenario_set

        return make_scenario_set(count, seed)
    if path is None:
        raise RacbfError(f"--source {source} needs --path")
    from racbf.data import load_scenes

    scenes = [s for s in load_scenes(source, path) if s.ego_id in s.agent_ids][:count]
    if not scenes:
        raise RacbfError(f"{path}: no scene with an ego among its agents to control")
    return scenes


def evaluate(
    scenarios: Sequence[ScenarioSpec | Scene],
    model: Path | str | None,
    config: EvaluationConfig,
    progress: bool = True,
) -> EvaluationResult:
    """Check the model first (before any rollout), then run every method."""
    validation = load_validation(model)
    if "learned" in config.methods:
        load_predictor(str(model))  # a bad model fails here, not after the other methods ran
    start = time.perf_counter()
    results = evaluate_methods(
        scenarios, None if model is None else str(model), config, progress=progress
    )
    summary = atomic.json_safe(closed_loop_summary(results, validation))
    assert isinstance(summary, dict)
    return EvaluationResult(summary, results, config, round(time.perf_counter() - start, 1))


def write_evaluation(result: EvaluationResult, out_dir: Path) -> None:
    """Write the evaluation outputs (module docstring) into the existing folder ``out_dir``."""
    write_closed_loop(result.summary, out_dir)
    write_scenario_csv(result.results, out_dir / "scenarios.csv")
    atomic.write_text(out_dir / "config.yaml", config_to_yaml(result.config))
    if result.config.gifs == 0:
        return
    (out_dir / "animations").mkdir(exist_ok=True)
    for method, k in pick_animations(result.results, result.config.gifs):
        r = result.results[method][k]
        animate_rollout(
            r.scene,
            out_dir / "animations" / f"{method}_{r.scenario_id}.gif",
            title=f"{method}: {r.scenario_id}",
            collision_time=r.collision_time,
            ego_id=r.scene.ego_id,
        )
