"""``racbf evaluate``: the closed-loop comparison of the four filters (paper Sec. V-C, Table 1).

Every method faces the same scenarios (fixed by seed). The ego's desired input is the human-like
driver plus 1 m/s² (:mod:`racbf.agents.nominal`); the filtered ego
(:mod:`racbf.agents.filtered`) filters it with the RA-CBF QP (eq. 9) against every neighbour:
``none`` (unfiltered), ``worst_case`` (eq. 6), ``even_split`` (γ ≡ 0) and ``learned`` (γ from a
trained run). Metrics are the registry :data:`racbf.sim.metrics.TABLE1`.

Scenarios: simulated highway-env specs (``--source sim``), or the windows of real logs
(:func:`log_scenarios`): every window (``load_scenes`` cuts 10 s windows every 5 s) in which
the recorded ego (``scene.ego_id``) is observed becomes a scenario; the ego is replaced by the
filtered ego driving its logged route from its first logged state, the other agents follow
their logged paths with reactive IDM speed control (:mod:`racbf.sim.log_traffic`).

Collisions are judged by culpability (:func:`judge_collision`): the first ego collision of
every rollout, whichever filter drove, gets the RA-CBF verdict of
:func:`racbf.forensics.analyze_crash` with one γ for all methods (the trained γ of ``--model``;
the even split γ ≡ 0 without a model, which the outputs say) and the RSS verdict of
:func:`racbf.forensics.rss_verdict`; ``closed_loop.json`` reports the fractions of scenarios
whose first ego collision put the fault on the ego, the other agent or neither
(:data:`racbf.sim.metrics.FAULT_KEYS`; they sum to ``collision_rate``). A scenario whose ego
starts overlapping another box (a logged ego placed over another car) collides at t = 0 under
every method: it is judged and listed like the others but left out of every collision rate, and
counted per method as ``starts_in_collision`` (``collision_scenarios``: the scenarios the rates
are over).

Outputs of :func:`write_evaluation`: ``closed_loop.json``, ``closed_loop.md``,
``scenarios.csv`` (one row per method and scenario, with its verdict), ``collisions.json``
(every judged collision with the verdicts' reasoning), ``animations/*.gif`` and
``config.yaml`` (the full :class:`EvaluationConfig`, readable by ``racbf evaluate --config``).
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from racbf import atomic
from racbf.agents.filtered import FilteredPolicyFactory
from racbf.agents.nominal import NominalConfig
from racbf.config import config_to_yaml, validate_finite
from racbf.control.filter import MODES, FilterConfig
from racbf.data.parallel import ray_map
from racbf.data.scene import Scene
from racbf.errors import RacbfError
from racbf.forensics import NOT_APPLICABLE, analyze_crash, even_split, find_crashes, rss_verdict
from racbf.forensics.verdict import GammaFn
from racbf.pipelines.forensics import ForensicsConfig, load_gamma, with_model
from racbf.sim.agents import EGO_ID
from racbf.sim.metrics import (
    FAULT_KEYS,
    TABLE1,
    aggregate_metrics,
    fault_rates,
    rollout_metrics,
)
from racbf.sim.rollout import RolloutConfig, RolloutResult, run_grid
from racbf.sim.scenarios import ScenarioSpec
from racbf.viz.animation import rollout_gif
from racbf.viz.report import table1_markdown

if TYPE_CHECKING:
    from rerun import RecordingStream

DT = 0.1  # control period of the closed loop, s (10 Hz)
HORIZON_S = 10  # closed-loop horizon, s
EVAL_COST = "acceleration"  # the filter's QP cost: a vs lateral v·ω, both m/s² (see below)
MAX_SCENARIOS = 100_000  # --scenarios: 800x Table 1's 120 (days of rollouts), not 10⁹ specs


@dataclass(frozen=True)
class EvaluationConfig:
    """What ``racbf evaluate`` runs.

    Attributes:
        methods: filters to compare (default: all of :data:`racbf.control.filter.MODES`).
        workers: parallel rollouts (Ray when > 1); ray_address: an existing Ray cluster.
        seed: seeds the controllers; scenario sets carry their own seeds.
        neighbour_radius: neighbours within this distance get a constraint, m.
        others: logged scenes only — ``"idm"`` (reactive) or ``"replay"``.
        gamma_every: re-evaluate the learned γ every this many steps; 1 (default) = at every
            control step, against all neighbours in one batch (5 = 2 Hz, the rate of the
            nuScenes keyframes the paper learned from, held in between). On 8 simulated
            scenarios (learned method, one worker, a shared 2-core machine) every step took
            0.75–1.05× the time of every 5th with a state-only model and 1.3–1.7× with the
            small CNN, whose rasters are rendered per call (``bench/experiments/gamma_rate.py``).
        nominal: the human-like driver of u_des.
        gifs: rollouts animated.
        judge: how each rollout's first ego collision is judged (:func:`judge_collision`):
            the RA-CBF verdict (its α and barrier are replaced by the trained run's), RSS,
            right of way and the overlap depth below which a collision is left unclear.
        filter: base filter settings; each method sets its ``mode``. The default cost weighs
            longitudinal against lateral acceleration (a vs v·ω, both m/s²; w_lat = 1), the
            road-boundary rows keep the ego on the road, the kink rows handle parallel faces
            and, where no input meets every row, the ego brakes at least as hard as u_des
            (``keep_braking``; :mod:`racbf.control.filter`, :mod:`racbf.control.road`); a
            turning neighbour also gets the row of its chord flow (``chord_neighbours``,
            :mod:`racbf.agents.prediction`) and the ego brakes to a stop, never reversing; see
            ``bench/experiments/filter_weights.py`` for the measured comparison.
    """

    methods: tuple[str, ...] = MODES
    workers: int = 1
    ray_address: str | None = None
    seed: int = 0
    neighbour_radius: float = 30.0
    others: str = "idm"
    gamma_every: int = 1
    filter: FilterConfig = field(default_factory=lambda: FilterConfig(cost=EVAL_COST))
    nominal: NominalConfig = field(default_factory=NominalConfig)
    gifs: int = 3
    judge: ForensicsConfig = field(default_factory=ForensicsConfig)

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
    factories = {
        method: FilteredPolicyFactory(
            replace(config.filter, mode=method),
            None if model_dir is None else str(model_dir),
            config.gamma_every,
        )
        for method in config.methods
    }
    if progress:
        names = ", ".join(config.methods)
        print(f"closed loop: {names} ({len(scenarios)} scenarios each)", flush=True)
    return run_grid(
        scenarios,
        factories,
        workers=config.workers,
        ray_address=config.ray_address,
        seed=config.seed,
        others=config.others,
        config=rollout_config,
        nominal=config.nominal,
        progress=progress,
    )


@dataclass(frozen=True)
class CollisionJudge:
    """One judge for the collisions of every method.

    Attributes:
        gamma_fn: γ of the RA-CBF verdict (the trained run's, or the even split γ ≡ 0).
        config: the verdict, RSS and right-of-way settings (α and barrier of the run).
        gamma: how γ was chosen, in words (written to ``closed_loop.json``).
    """

    gamma_fn: GammaFn
    config: ForensicsConfig
    gamma: str

    def to_json(self) -> dict:
        verdict = self.config.verdict
        return {
            "gamma": self.gamma,
            "window_s": verdict.window,
            "alpha": verdict.alpha,
            "rss": self.config.with_rss,
            "rule": "each scenario's first ego collision: RA-CBF culpable = the larger "
            "integrated constraint violation over the window before first contact, 'unclear' "
            f"when margin < {verdict.unclear_margin:g} or max violation < "
            f"{verdict.min_violation:g}; RSS: the agent that failed its proper response "
            "('both' counts as ego at fault, 'neither' and 'not applicable' as unclear)",
        }


def collision_judge(
    model: Path | str | None, config: ForensicsConfig, label: str | None = None
) -> CollisionJudge:
    """The judge of ``--model`` (its γ, α and barrier), or the even split without a model;
    ``label`` names the model in the outputs (default: its path)."""
    if model is None:
        return CollisionJudge(even_split, config, "the even split γ ≡ 0 (no --model was given)")
    gamma_fn, model_verdict = load_gamma(model)
    return CollisionJudge(
        gamma_fn, with_model(config, model_verdict), f"learned γ of {label or model}"
    )


@dataclass(frozen=True)
class CollisionVerdict:
    """The verdicts on one rollout's first ego collision.

    Attributes:
        other: id of the agent the ego collided with.
        time: first contact, s since the rollout's start.
        fault: the RA-CBF verdict, one of :data:`racbf.sim.metrics.FAULTS`.
        culpable: the RA-CBF culpable agent's id, or "unclear".
        margin: the RA-CBF clear-cut margin ∈ [0, 1].
        reasoning: the RA-CBF verdict in words.
        rss_fault: RSS's verdict as one of FAULTS (None when RSS is off).
        rss_responsible: RSS's own answer (an id, "both", "neither" or "not applicable").
        rss_reason: RSS's verdict in words.
    """

    other: str
    time: float
    fault: str
    culpable: str
    margin: float
    reasoning: str
    rss_fault: str | None
    rss_responsible: str | None
    rss_reason: str | None

    def to_json(self) -> dict:
        return {
            "other": self.other,
            "time": self.time,
            "fault": self.fault,
            "culpable": self.culpable,
            "margin": self.margin,
            "reasoning": self.reasoning,
            "rss_fault": self.rss_fault,
            "rss_responsible": self.rss_responsible,
            "rss_reason": self.rss_reason,
        }


def judge_collision(result: RolloutResult, judge: CollisionJudge) -> CollisionVerdict | None:
    """The verdicts on ``result``'s first ego collision (None without one).

    The first contact is found by :func:`racbf.forensics.find_crashes` on the two agents
    alone (cheap: one pair, whatever the number of agents), then judged on the whole recorded
    rollout, where a learned γ sees every agent and the map.
    """
    if not result.collided or result.collision_with is None:
        return None
    scene = _writable(result.scene)
    ego, other = scene.ego_id, result.collision_with
    pair = sorted((scene.agent_ids.index(ego), scene.agent_ids.index(other)))
    two = replace(
        scene,
        agent_ids=[scene.agent_ids[k] for k in pair],
        agent_types=[scene.agent_types[k] for k in pair],
        extents=scene.extents[pair],
        states=scene.states[pair],
        inputs=scene.inputs[pair],
        valid=scene.valid[pair],
    )
    config = judge.config
    crashes = find_crashes(two, vehicles_only=False, min_depth=config.min_depth)
    time_ = float(result.collision_time or 0.0)
    if not crashes:  # the overlap never got deeper than judge.min_depth
        why = f"the overlap stayed within judge.min_depth = {config.min_depth:g} m: unclear"
        unjudged = (None, None, None) if not config.with_rss else ("unclear", NOT_APPLICABLE, why)
        return CollisionVerdict(other, time_, "unclear", "unclear", 0.0, why, *unjudged)
    crash = replace(crashes[0], agent_a=pair[crashes[0].agent_a], agent_b=pair[crashes[0].agent_b])
    analysis = analyze_crash(scene, crash, judge.gamma_fn, config.verdict)
    verdict = CollisionVerdict(
        other,
        round(float(crash.time), 6),  # a multiple of dt, without the float noise
        _fault(analysis.culpable, ego, other),
        analysis.culpable,
        float(analysis.margin),
        analysis.reasoning,
        None,
        None,
        None,
    )
    if not config.with_rss:
        return verdict
    priority = None if config.priority == "same" else "infer"
    rss = rss_verdict(scene, crash, config.verdict.window, priority, config.rss)
    # RSS "both": the ego failed its proper response too, so it is (also) at fault
    rss_fault = "ego" if rss.responsible == "both" else _fault(rss.responsible, ego, other)
    return replace(
        verdict, rss_fault=rss_fault, rss_responsible=rss.responsible, rss_reason=rss.reason
    )


def _writable(scene: Scene) -> Scene:
    """``scene`` with writable arrays (a rollout that came back from a Ray worker has
    read-only ones, which torch warns about)."""
    if scene.states.flags.writeable and scene.inputs.flags.writeable:
        return scene
    return replace(
        scene,
        extents=scene.extents.copy(),
        states=scene.states.copy(),
        inputs=scene.inputs.copy(),
        valid=scene.valid.copy(),
    )


def _fault(who: str, ego: str, other: str) -> str:
    return "ego" if who == ego else "other" if who == other else "unclear"


Verdicts = dict[str, list[CollisionVerdict | None]]
"""Per method, per scenario: the verdict on its first ego collision (None: no collision)."""


def judge_collisions(results: dict[str, list[RolloutResult]], judge: CollisionJudge) -> Verdicts:
    """:func:`judge_collision` on every rollout of every method."""
    return {m: [judge_collision(r, judge) for r in rollouts] for m, rollouts in results.items()}


def closed_loop_summary(
    results: dict[str, list[RolloutResult]],
    validation: dict[str, float] | None,
    verdicts: Verdicts | None = None,
    judge: CollisionJudge | None = None,
) -> dict:
    """The ``closed_loop.json`` dict: per method the metric keys of
    :data:`racbf.sim.metrics.TABLE1` (the model's validation constraint violation, None for
    ``none`` and without a model; the collision split, None without ``verdicts``) and
    ``collision_scenarios``, the number of scenarios the collision rates are over (those that
    do not start in collision; ``starts_in_collision`` counts the others)."""
    methods = {}
    for method, rollouts in results.items():
        found: dict[str, float | None] = {**aggregate_metrics(rollouts)}
        found["validation_constraint_violation"] = (validation or {}).get(method)
        judged = (verdicts or {}).get(method)
        starts = [r.starts_in_collision for r in rollouts]
        if judged is not None:
            ra_cbf = [None if v is None else v.fault for v in judged]
            found.update(fault_rates(ra_cbf, "ra_cbf", starts))
            rss = [None if v is None else v.rss_fault for v in judged]
            if all(v is None or f is not None for v, f in zip(judged, rss, strict=True)):
                found.update(fault_rates(rss, "rss", starts))
        methods[method] = {m.key: found.get(m.key) for m in TABLE1}
        methods[method]["collision_scenarios"] = len(rollouts) - sum(starts)
    num = len(next(iter(results.values()))) if results else 0
    summary = {"scenarios": num, "dt": DT, "horizon_s": HORIZON_S, "methods": methods}
    if judge is not None:
        summary["judge"] = judge.to_json()
    return summary


def write_scenario_csv(
    results: dict[str, list[RolloutResult]], path: Path, verdicts: Verdicts | None = None
) -> None:
    """One row per (method, scenario): the collision and its verdicts, then the scenario's
    value of every closed-loop metric of :data:`racbf.sim.metrics.TABLE1` (the collision
    split as 0/1, empty where the scenario starts in collision)."""
    keys = [m.key for m in TABLE1 if m.closed_loop and m.key != "collision_rate"]
    head = ("method", "scenario_id", "kind", "collided", "collision_time", "collision_with")
    verdict_cols = ("fault", "culpable", "margin", "rss_fault", "rss_responsible")
    with atomic.output_file(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(head + verdict_cols + tuple(keys))
        for method, rollouts in results.items():
            judged = (verdicts or {}).get(method) or [None] * len(rollouts)
            for r, v in zip(rollouts, judged, strict=True):
                m: dict[str, float | None] = {**rollout_metrics(r)}
                for judge, by_fault in FAULT_KEYS.items():
                    fault = None if v is None else v.fault if judge == "ra_cbf" else v.rss_fault
                    for name, key in by_fault.items():
                        known = verdicts is not None and (v is None or fault is not None)
                        known = known and not r.starts_in_collision  # out of the rates
                        m[key] = float(fault == name) if known else None
                writer.writerow(
                    (
                        method,
                        r.scenario_id,
                        r.kind,
                        int(r.collided),
                        "" if r.collision_time is None else f"{r.collision_time:.1f}",
                        r.collision_with or "",
                    )
                    + _verdict_cells(v)
                    + tuple("" if m[k] is None else f"{m[k]:.4f}" for k in keys)
                )


def _verdict_cells(v: CollisionVerdict | None) -> tuple[str, ...]:
    if v is None:
        return ("",) * 5
    return (v.fault, v.culpable, f"{v.margin:.3f}", v.rss_fault or "", v.rss_responsible or "")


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
        seconds: wall time of the rollouts and the judging, s.
        verdicts: per method and scenario, the verdict on its first ego collision.
        judge_seconds: of ``seconds``, the time spent judging collisions, s.
    """

    summary: dict
    results: dict[str, list[RolloutResult]]
    config: EvaluationConfig
    seconds: float
    verdicts: Verdicts = field(default_factory=dict)
    judge_seconds: float = 0.0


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


def scenario_sources(sources: Sequence[str], paths: Sequence[str]) -> list[tuple[str, str | None]]:
    """Pair ``--source`` options with ``--path`` options in the order given: ``sim`` alone
    (no path), or one or more log sources, each with its own path."""
    sources = list(sources) or ["sim"]
    if "sim" in sources:
        if len(sources) > 1 or paths:
            raise RacbfError("--source sim takes no --path and cannot be mixed with log sources")
        return [("sim", None)]
    if len(paths) != len(sources):
        raise RacbfError(
            f"give one --path per log --source, in the same order ({len(sources)} "
            f"--source, {len(paths)} --path)"
        )
    return list(zip(sources, paths, strict=True))


def check_scenario_count(count: int) -> int:
    """``count`` (``--scenarios``); a RacbfError unless 1 <= count <= :data:`MAX_SCENARIOS`."""
    if not 1 <= count <= MAX_SCENARIOS:
        raise RacbfError(f"--scenarios must be 1 to {MAX_SCENARIOS}, got {count}")
    return count


def scenario_set(source: str, path: str | None, count: int, seed: int) -> list:
    """Simulated scenario specs (``source`` ``"sim"``), or :func:`log_scenarios` of one
    source."""
    check_scenario_count(count)
    if source == "sim":
        from racbf.sim.scenarios import make_scenario_set

        return make_scenario_set(count, seed)
    if path is None:
        raise RacbfError(f"--source {source} needs --path")
    return log_scenarios([(source, path)], count)


def log_scenarios(sources: Sequence[tuple[str, str | None]], count: int) -> list[Scene]:
    """The first ``count`` windows (all of them when there are fewer) of logged scenes in
    which the recorded ego is observed, each with that ego renamed ``"ego"`` (the agent the
    rollout replaces; a different logged agent called ``"ego"`` becomes ``"log-ego"``).

    The order is fixed: the ``(source, path)`` pairs as given; within one, the recordings in
    the adapter's listed order (:func:`racbf.data.loader.recordings`: sorted files, for AV2
    sorted log folders and then scenario files); within a recording, its windows by start
    time (``load_scenes`` cuts 10 s windows every 5 s, plus one ending at the recording's end;
    a recording of at most 10 s stays whole). Recordings are loaded one at a time, so only
    as many as the ``count`` windows need are read.
    """
    check_scenario_count(count)
    scenes: list[Scene] = []
    for source, path in sources:
        for scene in _log_windows(source, path):
            e = scene.agent_ids.index(scene.ego_id) if scene.ego_id in scene.agent_ids else -1
            if e >= 0 and scene.valid[e].any():
                scenes.append(as_ego_scene(scene))
            if len(scenes) == count:
                return scenes
    if not scenes:
        where = ", ".join(str(p) for _, p in sources)
        raise RacbfError(f"{where}: no window with its ego among the agents to control")
    return scenes


def _log_windows(source: str, path: str | None) -> Iterator[Scene]:
    """The windows of ``path``, recording after recording (see :func:`log_scenarios`)."""
    from racbf.data import load_scenes
    from racbf.data.loader import recordings, skips_bad_recordings
    from racbf.data.skipped import skip

    skip_bad = skips_bad_recordings(source, path)
    for recording in recordings(source, path):
        try:
            scenes = load_scenes(source, recording)
        except RacbfError as err:
            if not skip_bad:
                raise
            skip(str(err))
            continue
        yield from scenes


def as_ego_scene(scene: Scene) -> Scene:
    """``scene`` with its ego (``scene.ego_id``) called :data:`racbf.sim.agents.EGO_ID`, the
    id the rollout replaces (any other agent of that id becomes ``"log-ego"``)."""
    if scene.ego_id == EGO_ID:
        return scene
    ids = [
        EGO_ID if a == scene.ego_id else f"log-{EGO_ID}" if a == EGO_ID else a
        for a in scene.agent_ids
    ]
    if len(set(ids)) != len(ids):
        raise RacbfError(f"scene {scene.scene_id}: agent ids clash after renaming its ego")
    return replace(scene, agent_ids=ids, ego_id=EGO_ID)


def evaluate(
    scenarios: Sequence[ScenarioSpec | Scene],
    model: Path | str | None,
    config: EvaluationConfig,
    progress: bool = True,
    model_label: str | None = None,
) -> EvaluationResult:
    """Check the model first (before any rollout), run every method, then judge every
    rollout's first ego collision (:func:`judge_collision`) with the one judge of ``model``
    (named ``model_label`` in the outputs, default its path)."""
    validation = load_validation(model)
    if "learned" in config.methods:
        load_gamma(str(model))  # a bad model fails here, not after the other methods ran
    judge = collision_judge(model, config.judge, model_label)
    start = time.perf_counter()
    results = evaluate_methods(
        scenarios, None if model is None else str(model), config, progress=progress
    )
    judging = time.perf_counter()
    verdicts = judge_collisions(results, judge)
    judge_seconds = round(time.perf_counter() - judging, 1)
    if progress:
        count = sum(v is not None for judged in verdicts.values() for v in judged)
        print(f"judged {count} collisions in {judge_seconds} s ({judge.gamma})", flush=True)
    summary = atomic.json_safe(closed_loop_summary(results, validation, verdicts, judge))
    assert isinstance(summary, dict)
    return EvaluationResult(
        summary,
        results,
        config,
        round(time.perf_counter() - start, 1),
        verdicts,
        judge_seconds,
    )


def collisions_json(result: EvaluationResult) -> dict:
    """``collisions.json``: every judged collision, by method, with the verdicts in words."""
    records = [
        {
            "method": method,
            "scenario_id": r.scenario_id,
            "starts_in_collision": r.starts_in_collision,
            **v.to_json(),
        }
        for method, rollouts in result.results.items()
        for r, v in zip(rollouts, result.verdicts.get(method, []), strict=False)
        if v is not None
    ]
    return {"judge": result.summary.get("judge"), "collisions": records}


def write_evaluation(result: EvaluationResult, out_dir: Path) -> None:
    """Write the evaluation outputs (module docstring) into the existing folder ``out_dir``."""
    write_closed_loop(result.summary, out_dir)
    write_scenario_csv(result.results, out_dir / "scenarios.csv", result.verdicts or None)
    atomic.write_json(out_dir / "collisions.json", atomic.json_safe(collisions_json(result)))
    atomic.write_text(out_dir / "config.yaml", config_to_yaml(result.config))
    if result.config.gifs == 0:
        return
    (out_dir / "animations").mkdir(exist_ok=True)
    picked = [
        (method, result.results[method][k])
        for method, k in pick_animations(result.results, result.config.gifs)
    ]
    jobs = [
        _GifJob(r.scene, f"{method}: {r.scenario_id}", r.collision_time) for method, r in picked
    ]
    config = result.config
    if config.workers > 1 or config.ray_address is not None:  # drawn on the rollouts' workers
        gifs = ray_map(_draw_gif, jobs, config.workers, config.ray_address)
    else:
        gifs = [_draw_gif(job) for job in jobs]
    for (method, r), gif in zip(picked, gifs, strict=True):
        atomic.write_bytes(out_dir / "animations" / f"{method}_{r.scenario_id}.gif", gif)


def write_recording(result: EvaluationResult, path: Path) -> None:
    """The Rerun recording of every rollout and verdict (:mod:`racbf.viz.rerun_log`) at
    ``path``, written atomically (``--record``; check ``path`` first with
    :func:`racbf.atomic.check_output_file`)."""
    from racbf.viz.rerun_log import recording

    with recording(path) as stream:
        record_evaluation(stream, result)


def record_evaluation(stream: RecordingStream, result: EvaluationResult) -> None:
    """Log every rollout and verdict of ``result`` into ``stream``, with the α and barrier of
    the filter that drove (:func:`racbf.viz.rerun_log.log_evaluation`)."""
    from racbf.viz.rerun_log import log_evaluation

    filt = result.config.filter
    log_evaluation(stream, result.results, result.verdicts, filt.alpha, filt.barrier)


@dataclass(frozen=True)
class _GifJob:
    scene: Scene
    title: str
    collision_time: float | None


def _draw_gif(job: _GifJob) -> bytes:
    return rollout_gif(
        job.scene, title=job.title, collision_time=job.collision_time, ego_id=job.scene.ego_id
    )
