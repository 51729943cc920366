"""``racbf evaluate``: the closed-loop comparison of Table 1 (paper Sec. V-C)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from racbf.cli.options import ConfigOption, OverwriteOption, load_or_default, override, positive
from racbf.errors import RacbfError


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)


def evaluate(
    out: Annotated[Path, typer.Option("--out", help="Output folder E.")],
    model: Annotated[
        Path | None, typer.Option("--model", help="Trained run (for 'learned').")
    ] = None,
    scenarios: Annotated[int, typer.Option("--scenarios", help="Number of scenarios.")] = 120,
    source: Annotated[
        str,
        typer.Option(
            "--source", help="sim, or a log source (av2, nuscenes, csv, scenarionet, commonroad)."
        ),
    ] = "sim",
    path: Annotated[str | None, typer.Option("--path", help="Data path of a log source.")] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Parallel rollouts (Ray).")
    ] = None,
    ray_address: Annotated[
        str | None, typer.Option("--ray-address", help="Existing Ray cluster.")
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Scenario-set and controller seed.")
    ] = None,
    methods: Annotated[
        str | None,
        typer.Option("--methods", help="Comma-separated: none, worst_case, even_split, learned."),
    ] = None,
    others: Annotated[
        str | None, typer.Option("--others", help="Logs: idm (reactive) | replay.")
    ] = None,
    gifs: Annotated[int | None, typer.Option("--gifs", help="Rollouts to animate.")] = None,
    config: ConfigOption = None,
    overwrite: OverwriteOption = False,
) -> None:
    """Closed-loop comparison: writes E/closed_loop.json, E/closed_loop.md, E/scenarios.csv,
    E/animations/*.gif and E/config.yaml."""
    from racbf import atomic
    from racbf.pipelines.evaluate import EvaluationConfig, evaluate, scenario_set, write_evaluation
    from racbf.viz.report import table1_markdown

    chosen = None
    if methods is not None:
        chosen = [m.strip() for m in methods.split(",") if m.strip()]
        if not chosen:
            raise RacbfError("--methods: choose at least one method")
    cfg = override(
        load_or_default(EvaluationConfig, config),
        "options",
        methods=chosen,
        workers=workers,
        ray_address=ray_address,
        seed=seed,
        others=others,
        gifs=gifs,
    )
    if "learned" in cfg.methods and model is None:
        raise RacbfError("--methods includes 'learned': pass --model RUN")
    positive(scenarios, "--scenarios")
    with atomic.output_dir(out, overwrite=overwrite, inputs=[model, path]) as staging:
        specs = scenario_set(source, path, scenarios, cfg.seed)
        result = evaluate(specs, model, cfg)
        write_evaluation(result, staging)
    typer.echo(table1_markdown(result.summary))
    typer.echo(f"wrote {out}/closed_loop.json in {result.seconds} s")
