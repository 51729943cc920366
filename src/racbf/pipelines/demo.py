"""``racbf demo``: the whole pipeline on simulated traffic, with no download.

simulated traffic → prepared data → trained γ → closed-loop evaluation (four methods) →
forensics on the crashes found → responsibility surfaces → ``report.html`` / ``report.md``,
and ``config.yaml`` (the :class:`DemoConfig` that ran).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from rich.console import Console

from racbf import atomic
from racbf.config import config_to_yaml, validate_finite
from racbf.data import load_scenes
from racbf.data.prepared import load_prepared, load_prepared_pairs, save_prepared
from racbf.learn.config import TrainConfig
from racbf.learn.train import fit
from racbf.pipelines.evaluate import (
    EvaluationConfig,
    EvaluationResult,
    evaluate,
    record_evaluation,
    write_evaluation,
)
from racbf.pipelines.forensics import ForensicsConfig, load_gamma, run_forensics, with_model
from racbf.pipelines.surfaces import plot_surfaces
from racbf.pipelines.warmup import background_warmup
from racbf.sim.scenarios import make_scenario_set
from racbf.viz.report import ReportContent, write_report


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the demo's steps (``--quick`` shrinks them; the pipeline stays the same).

    Attributes:
        train_scenes: simulated scenes recorded as demonstrations.
        epochs: training epochs of γ.
        scenarios: closed-loop scenarios per method (the paper: 120).
        workers: parallel rollouts (Ray when > 1).
        seed: seeds the demonstrations, training and scenario set.
        forensic_crashes: crashes analysed at most.
        gifs: rollouts animated.
    """

    train_scenes: int = 24
    epochs: int = 8
    scenarios: int = 120
    workers: int = 2
    seed: int = 0
    forensic_crashes: int = 4
    gifs: int = 3

    def __post_init__(self) -> None:
        validate_finite(self)
        if min(self.train_scenes, self.epochs, self.scenarios, self.workers) < 1:
            raise ValueError("train_scenes, epochs, scenarios and workers must be ≥ 1")
        if self.forensic_crashes < 0 or self.gifs < 0:
            raise ValueError("forensic_crashes and gifs must be ≥ 0")

    @classmethod
    def quick(cls, **overrides: Any) -> DemoConfig:
        return replace(
            cls(train_scenes=8, epochs=3, scenarios=12, forensic_crashes=2, gifs=2), **overrides
        )


class _Steps:
    """Times each step, prints it, and keeps (name, seconds, summary) for the report."""

    def __init__(self, console: Console) -> None:
        self.console = console
        self.done: list[tuple[str, float, str]] = []

    def run(self, name: str, fn: Callable[[], tuple[Any, str]]) -> Any:
        self.console.rule(f"[bold]{name}")
        start = time.perf_counter()
        value, summary = fn()
        seconds = time.perf_counter() - start
        self.done.append((name, seconds, summary))
        self.console.print(f"[green]✓[/green] {name}: {summary} ({seconds:.1f} s)")
        return value


def run_demo(
    out: Path,
    config: DemoConfig,
    console: Console | None = None,
    overwrite: bool = False,
    record: Path | None = None,
) -> dict:
    """Run every step into ``out`` (claimed and written atomically, :mod:`racbf.atomic`);
    with ``record``, also a Rerun recording of the closed loop and the forensics there
    (:mod:`racbf.viz.rerun_log`). Returns the closed-loop summary."""
    console = console or Console()
    steps = _Steps(console)
    # the kernels compile in a second process while the demonstrations are simulated
    with atomic.output_dir(out, overwrite=overwrite) as d, background_warmup():
        (d / "figures").mkdir()
        atomic.write_text(d / "config.yaml", config_to_yaml(config))
        _prepare(d, config, steps)
        metrics = _train(d, config, steps)
        evaluation = _evaluate(d, config, steps)
        forensics = _forensics(d, config, evaluation.results, steps)
        figures = _surfaces(d, steps)
        _report(d, config, evaluation.summary, metrics, forensics, figures, steps)
        if record is not None:
            _record(record, config, evaluation, forensics)
        console.print(f"report: {out / 'report.html'}")
    return evaluation.summary


def _prepare(d: Path, config: DemoConfig, steps: _Steps) -> None:
    def work() -> tuple[dict, str]:
        scenes = load_scenes("sim", None, num_scenes=config.train_scenes, seed=config.seed)
        summary = save_prepared(
            scenes,
            d / "data",
            source="sim",
            options={"num_scenes": config.train_scenes, "seed": config.seed},
        )
        return summary, (
            f"{summary['scenes']} scenes, {summary['agents']} agents, {summary['pairs']} pairs"
        )

    steps.run("simulated demonstrations (highway-env)", work)


def _train(d: Path, config: DemoConfig, steps: _Steps) -> dict:
    def work() -> tuple[dict, str]:
        scenes, rows = load_prepared(d / "data"), load_prepared_pairs(d / "data")
        metrics = fit(
            scenes, rows, d / "model", TrainConfig(epochs=config.epochs, seed=config.seed)
        )
        assert metrics is not None  # fit returns None only on the other ranks of a DDP run
        v = metrics["validation_constraint_violation"]
        return metrics, (
            f"{config.epochs} epochs; held-out violation learned "
            f"{100 * v['learned']:.1f} %, even split {100 * v['even_split']:.1f} %, "
            f"worst case {100 * v['worst_case']:.1f} %"
        )

    return steps.run("learn γ (paper Sec. IV)", work)


def _evaluate(d: Path, config: DemoConfig, steps: _Steps) -> EvaluationResult:
    def work() -> tuple[EvaluationResult, str]:
        specs = make_scenario_set(config.scenarios, config.seed)
        ev = evaluate(
            specs,
            d / "model",
            EvaluationConfig(workers=config.workers, seed=config.seed, gifs=config.gifs),
            model_label="model/ (this demo's racbf train run)",
        )
        (d / "evaluation").mkdir()
        write_evaluation(ev, d / "evaluation")
        for name in ("closed_loop.json", "closed_loop.md"):
            atomic.write_bytes(d / name, (d / "evaluation" / name).read_bytes())
        rates = [
            f"{m} {_percent(v['collision_rate'])} "
            f"(ego at fault {_percent(v.get('ego_at_fault_collision_rate'))})"
            for m, v in ev.summary["methods"].items()
        ]
        return ev, "collision rate " + ", ".join(rates)

    return steps.run(f"closed loop ({config.scenarios} scenarios × 4 methods)", work)


def _crashed(config: DemoConfig, results: dict) -> list:
    """The scenes of the crashed rollouts the forensics step analyses."""
    return [
        r.scene
        for method in ("none", "even_split", "learned", "worst_case")
        for r in results.get(method, [])
        if r.collided
    ][: config.forensic_crashes]


def _record(path: Path, config: DemoConfig, evaluation: EvaluationResult, forensics: dict) -> None:
    from racbf.viz.rerun_log import log_forensics, recording

    with recording(path) as stream:
        record_evaluation(stream, evaluation)
        log_forensics(stream, _crashed(config, evaluation.results), forensics)


def _forensics(d: Path, config: DemoConfig, results: dict, steps: _Steps) -> dict:
    def work() -> tuple[dict, str]:
        crashed = _crashed(config, results)
        gamma_fn, model_verdict = load_gamma(d / "model")
        found = run_forensics(
            crashed,
            gamma_fn,
            with_model(ForensicsConfig(), model_verdict),
            d,
            figures_subdir="figures",
        )
        verdicts = ", ".join(str(c["culpable"]) for c in found["crashes"]) or "no crash"
        return found, (
            f"{len(found['crashes'])} crashes in {len(crashed)} crashed rollouts: "
            f"culpable {verdicts}"
        )

    return steps.run("forensics (paper Sec. V-D)", work)


def _surfaces(d: Path, steps: _Steps) -> list[tuple[str, str]]:
    def work() -> tuple[list[tuple[str, str]], str]:
        gamma_fn, verdict = load_gamma(d / "model")
        written = plot_surfaces(gamma_fn, d / "figures", with_config=False, verdict=verdict)
        paths = [p for p in written if p.suffix == ".png"]
        figures = [
            (
                f"Responsibility surface (paper Fig. 3): {p.stem[len('surface_') :]}",
                f"figures/{p.name}",
            )
            for p in paths
        ]
        return figures, f"{len(paths)} surface figures"

    return steps.run("responsibility surfaces (paper Fig. 3)", work)


def _report(
    d: Path,
    config: DemoConfig,
    summary: dict,
    metrics: dict,
    forensics: dict,
    surfaces: list[tuple[str, str]],
    steps: _Steps,
) -> None:
    figures = list(surfaces)
    figures += [
        (f"Forensics: {Path(c['figure']).stem}", c["figure"])
        for c in forensics["crashes"]
        if c.get("figure")
    ]
    figures += [
        (f"Rollout: {p.stem}", str(p.relative_to(d)))
        for p in sorted((d / "evaluation" / "animations").glob("*.gif"))
    ]
    content = ReportContent(
        title="racbf demo: responsibility-aware CBFs on simulated traffic",
        closed_loop=summary,
        forensics=forensics,
        figures=figures,
        steps=steps.done,
        config={**asdict(config), "model": "model/ (racbf train run)"},
    )
    write_report(content, d)


def _percent(rate: float | None) -> str:
    """A rate as a percentage; None (no scenario to rate: each started in collision) as n/a."""
    return "n/a" if rate is None else f"{100 * rate:.1f} %"
