"""``racbf evaluate``: the closed-loop comparison of Table 1 (paper Sec. V-C)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

from racbf.errors import RacbfError


def load_validation(model_dir: Path | None) -> dict | None:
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
    """Simulated scenario specs, or logged scenes (at most ``count``) with an ``ego`` agent."""
    if source == "sim":
        from racbf.sim.scenarios import make_scenario_set

        return make_scenario_set(count, seed)
    if path is None:
        raise RacbfError(f"--source {source} needs --path")
    from racbf.data import load_scenes

    scenes = [s for s in load_scenes(source, path) if "ego" in s.agent_ids][:count]
    if not scenes:
        raise RacbfError(f"{path}: no scene with a recording car (agent 'ego') to control")
    return scenes


def run_evaluation(out: Path, scenarios: list, model: Path | None, config, gifs: int = 3,
                   progress: bool = True) -> dict:
    """Run every method and write the evaluation directory atomically; returns the summary."""
    from racbf import atomic
    from racbf.sim.evaluate import (
        closed_loop_summary,
        evaluate_methods,
        json_safe,
        pick_animations,
        write_closed_loop,
        write_scenario_csv,
    )
    from racbf.viz.animation import animate_rollout

    validation = load_validation(model)
    start = time.perf_counter()
    results = evaluate_methods(scenarios, None if model is None else str(model), config,
                               progress=progress)
    summary = json_safe(closed_loop_summary(results, validation))
    with atomic.output_dir(out) as tmp:
        write_closed_loop(summary, tmp)
        write_scenario_csv(results, tmp / "scenarios.csv")
        (tmp / "animations").mkdir()
        for method, k in pick_animations(results, gifs):
            r = results[method][k]
            animate_rollout(r.scene, tmp / "animations" / f"{method}_{r.scenario_id}.gif",
                            title=f"{method}: {r.scenario_id}", collision_time=r.collision_time)
        summary["seconds"] = round(time.perf_counter() - start, 1)
    return {"summary": summary, "results": results}


def register(app: typer.Typer) -> None:
    @app.command("evaluate")
    def evaluate(
        out: Path = typer.Option(..., "--out", help="output directory E"),
        model: Path = typer.Option(None, "--model", help="trained run (needed for 'learned')"),
        scenarios: int = typer.Option(120, "--scenarios", help="number of scenarios"),
        source: str = typer.Option("sim", "--source", help="sim | av2 | nuscenes | csv"),
        path: str = typer.Option(None, "--path", help="data path for log sources"),
        workers: int = typer.Option(1, "--workers", help="parallel rollouts on Ray"),
        ray_address: str = typer.Option(None, "--ray-address", help="existing Ray cluster"),
        seed: int = typer.Option(0, "--seed", help="scenario-set and controller seed"),
        methods: str = typer.Option("none,worst_case,even_split,learned", "--methods"),
        others: str = typer.Option("idm", "--others", help="logs: idm (reactive) | replay"),
        gifs: int = typer.Option(3, "--gifs", help="rollouts to animate"),
    ) -> None:
        """Closed-loop comparison: writes E/closed_loop.json, E/closed_loop.md,
        E/scenarios.csv and E/animations/*.gif."""
        from racbf.control.filter import MODES
        from racbf.sim.evaluate import EvaluationConfig

        chosen = tuple(m.strip() for m in methods.split(",") if m.strip())
        unknown = sorted(set(chosen) - set(MODES))
        if unknown:
            raise RacbfError(f"--methods: unknown {unknown}; choose from {', '.join(MODES)}")
        if "learned" in chosen and model is None:
            raise RacbfError("--methods includes 'learned': pass --model RUN")
        if others not in ("idm", "replay"):
            raise RacbfError(f"--others must be 'idm' or 'replay', got {others!r}")
        config = EvaluationConfig(methods=chosen, workers=workers, ray_address=ray_address,
                                  seed=seed, others=others)
        specs = scenario_set(source, path, scenarios, seed)
        summary = run_evaluation(out, specs, model, config, gifs)["summary"]
        from racbf.viz.report import table1_markdown

        typer.echo(table1_markdown(summary))
        typer.echo(f"wrote {out}/closed_loop.json in {summary['seconds']} s")
