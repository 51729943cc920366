"""``racbf evaluate``: the closed-loop comparison of Table 1 (paper Sec. V-C)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from racbf.cli.options import (
    ConfigOption,
    OverwriteOption,
    RecordOption,
    check_record,
    load_or_default,
    override,
)
from racbf.errors import RacbfError


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)


def evaluate(
    out: Annotated[Path, typer.Option("--out", help="Output folder E.")],
    model: Annotated[
        Path | None, typer.Option("--model", help="Trained run (for 'learned').")
    ] = None,
    scenarios: Annotated[
        int,
        typer.Option(
            "--scenarios",
            help="Number of scenarios (1 to 100000); on logs the first N windows in a fixed "
            "order (the sources as given, each recording's 10 s windows by start), all when "
            "fewer.",
        ),
    ] = 120,
    source: Annotated[
        list[str] | None,
        typer.Option(
            "--source",
            metavar="NAME",
            help="sim, or a log source (av2, nuscenes, csv, scenarionet, commonroad); "
            "repeat with one --path each to pool several logs (default: sim).",
        ),
    ] = None,
    path: Annotated[
        list[str] | None,
        typer.Option(
            "--path", metavar="PATH", help="Data path of each log --source, in the same order."
        ),
    ] = None,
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
    record: RecordOption = None,
    config: ConfigOption = None,
    overwrite: OverwriteOption = False,
) -> None:
    """Compare the filters in closed loop (paper Table 1).

    Writes E/closed_loop.json, E/closed_loop.md, E/scenarios.csv,
    E/collisions.json, E/animations/*.gif and E/config.yaml (and, with
    --record, a Rerun recording of every rollout). Every first ego
    collision is judged (RA-CBF culpability with the γ of --model, the even
    split without one; and RSS). On logs, the recorded ego of each window is
    replaced by the filtered ego; a recording of a folder that cannot be read
    is skipped with one line, and the run then exits 1 saying how many.
    """
    from racbf import atomic
    from racbf.data.skipped import counting
    from racbf.pipelines.evaluate import (
        EvaluationConfig,
        check_scenario_count,
        evaluate,
        log_scenarios,
        scenario_set,
        scenario_sources,
        write_evaluation,
        write_recording,
    )
    from racbf.pipelines.warmup import background_warmup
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
    check_scenario_count(scenarios)
    pairs = scenario_sources(source or [], path or [])
    check_record(record, out, overwrite, [model, *(path or [])])
    with (
        counting() as skipped,  # a bad recording of a folder is skipped with one line
        atomic.output_dir(out, overwrite=overwrite, inputs=[model, *(path or [])]) as staging,
        background_warmup(),  # compiles the kernels while the scenes are built or read
    ):
        if pairs[0][0] == "sim":
            specs = scenario_set("sim", None, scenarios, cfg.seed)
        else:
            specs = log_scenarios(pairs, scenarios)
            names = " + ".join(f"{s} {p}" for s, p in pairs)
            typer.echo(f"{len(specs)} logged windows from {names}")
        result = evaluate(specs, model, cfg)
        write_evaluation(result, staging)
        if record is not None:
            write_recording(result, record)
    typer.echo(table1_markdown(result.summary))
    typer.echo(
        f"wrote {out}/closed_loop.json in {result.seconds} s "
        f"(judging collisions: {result.judge_seconds} s)"
    )
    skipped.check()  # exit 1 after the outputs, saying how many recordings were skipped
