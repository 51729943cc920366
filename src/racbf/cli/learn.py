"""``racbf train`` (learn γ from prepared data) and ``racbf responsibility`` (annotate a log)."""

from __future__ import annotations

import contextlib
import time
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer

from racbf.cli.options import OverwriteOption
from racbf.errors import RacbfError


def register(app: typer.Typer) -> None:
    app.command("train")(train)
    app.command("responsibility")(responsibility)


def train(
    data: Annotated[
        list[Path],
        typer.Option(
            "--data",
            help="Directory of `racbf data prepare`; repeat to train on several at once.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Run directory to create (or --resume).")],
    epochs: Annotated[int | None, typer.Option(help="Epochs (overrides the config).")] = None,
    config: Annotated[Path | None, typer.Option("--config", help="YAML TrainConfig file.")] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Continue the run in --out from its last checkpoint, with its saved config.",
        ),
    ] = False,
    accelerator: Annotated[str | None, typer.Option(help="cpu (default), gpu, auto.")] = None,
    devices: Annotated[int | None, typer.Option(help="Devices per node.")] = None,
    strategy: Annotated[str | None, typer.Option(help="Lightning strategy, e.g. ddp.")] = None,
    num_nodes: Annotated[int | None, typer.Option("--num-nodes", help="Nodes (DDP).")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show bar.")] = True,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace a non-empty --out (never an input).")
    ] = False,
    workers: Annotated[
        int,
        typer.Option("--workers", help="Data-parallel Ray Train workers (1: this process)."),
    ] = 1,
    ray_address: Annotated[
        str | None, typer.Option("--ray-address", help="Existing Ray cluster to train on.")
    ] = None,
) -> None:
    """Learn the responsibility allocation γ from prepared data.

    Paper Sec. IV, V-B. Writes RUN/model.pt, RUN/config.yaml and
    RUN/metrics.json (held-out constraint violation rates, Table 1 row 1,
    overall and per source: the source of each --data is its summary.json's
    "source"). Without --config, data prepared with --all-types or a
    --theta-max above 100 train the every-user preset (agent-type features);
    vehicle pairs within 100° train the defaults. The pair samples are
    streamed from the prepared shards (D/samples), so memory does not grow
    with the corpus. With --workers K (or --ray-address) it trains
    data-parallel on Ray Train, K workers.
    """
    from racbf import atomic
    from racbf.data.prepared import read_summary
    from racbf.learn.config import load_train_config, preset_for
    from racbf.learn.train import fit_prepared

    if workers < 1:
        raise RacbfError(f"--workers must be at least 1, got {workers}")
    if resume and overwrite:
        raise RacbfError("--resume continues the run in --out; --overwrite would replace it")
    if epochs is not None and epochs < 1:
        raise RacbfError(f"--epochs must be at least 1, got {epochs}")
    if not resume:
        atomic.check_output(out, overwrite=overwrite, inputs=[*data, config])
    if resume and config is not None:
        raise RacbfError(f"{config}: --resume uses the run's saved config.yaml; drop --config")
    cfg = (
        load_train_config(config)
        if config is not None
        else preset_for([read_summary(d).get("pairs_options") or {} for d in data])
    )
    flags: dict[str, Any] = {  # TrainConfig fields of several types
        "accelerator": accelerator,
        "devices": devices,
        "strategy": strategy,
        "num_nodes": num_nodes,
    }
    chosen = {k: v for k, v in flags.items() if v is not None}
    try:
        cfg = replace(cfg, **chosen)
    except ValueError as err:
        raise RacbfError(f"bad training option: {err}") from err
    started = time.perf_counter()
    with atomic.lock(out):
        atomic.remove_stale_siblings(out)  # what killed runs left beside it
        replacing = overwrite and out.is_dir() and any(out.iterdir())
        # an overwritten run is set aside in a marked folder, restored if this run fails
        with atomic.set_aside(out) if replacing else contextlib.nullcontext():
            metrics: dict | None
            if workers > 1 or ray_address is not None:
                from racbf.learn.distributed import fit_on_ray

                metrics = fit_on_ray(
                    data,
                    out,
                    cfg,
                    workers=workers,
                    address=ray_address,
                    resume=resume,
                    epochs=epochs,
                    trainer_overrides=chosen,
                )
            else:
                metrics = fit_prepared(
                    data,
                    out,
                    cfg,
                    resume=resume,
                    epochs=epochs,
                    progress=progress,
                    trainer_overrides=chosen,
                )
    if metrics is None:  # another rank of a DDP run: rank 0 reports
        return
    rates = metrics["validation_constraint_violation"]
    typer.echo(
        f"trained on {metrics['train_constraints'] // 2} pair samples, validated on "
        f"{metrics['validation_constraints'] // 2} ({metrics['split']} split) in "
        f"{time.perf_counter() - started:.1f} s"
    )
    typer.echo(
        "held-out constraint violation: "
        + ", ".join(f"{k} {100 * v:.2f} %" for k, v in rates.items())
    )
    for name, fig in metrics.get("validation_per_source", {}).items():
        typer.echo(f"  {name}: " + _figures_line(fig))
    typer.echo(f"wrote {out / 'model.pt'}, {out / 'config.yaml'}, {out / 'metrics.json'}")


def load_datasets(data: list[Path]) -> tuple[list, list, list[str], list[str]]:
    """Scenes, pair rows, and the source and the recording of each scene of the prepared
    directories ``data``.

    A scene's source is its dataset label in ``summary.json`` (``files[].dataset``: e.g.
    ``scenarionet/nuscenes`` and ``scenarionet/waymo`` from one scenarionet folder), else the
    folder's ``source`` (folders prepared before the labels), else the folder's name. Its
    recording is ``files[].recording`` (CommonRoad IDs of one map are one recording): with the
    source, what a validation split must keep whole.
    """
    from racbf.data.prepared import (
        load_prepared,
        load_prepared_pairs,
        read_summary,
        scene_labels,
    )

    seen: set[Path] = set()
    scenes: list = []
    rows: list = []
    sources: list[str] = []
    recordings: list[str] = []
    for d in data:
        if d.resolve() in seen:
            raise RacbfError(f"--data {d}: given twice")
        seen.add(d.resolve())
        summary = read_summary(d)
        datasets, groups = scene_labels({**summary, "source": summary.get("source") or d.name})
        these = load_prepared(d)
        scenes += these
        rows += load_prepared_pairs(d)
        sources += datasets
        recordings += groups
    return scenes, rows, sources, recordings


def _figures_line(fig: dict) -> str:
    """One source's held-out figures (:mod:`racbf.learn.heldout`) on one line."""
    v, cf = fig["violation"], fig["car_following"]
    ratio = "n/a" if fig["learned_over_even"] is None else f"{fig['learned_over_even']:.2f}"
    follow = "n/a" if cf["follower_more"] is None else f"{100 * cf['follower_more']:.1f} %"
    return (
        f"{fig['pairs']} pairs, violation learned {100 * v['learned']:.2f} % / even "
        f"{100 * v['even_split']:.2f} % (×{ratio}) / worst {100 * v['worst_case']:.2f} %, "
        f"Σγ<0 {100 * fig['sum_gamma_negative']:.2f} %, follower γ > leader γ {follow} "
        f"of {cf['samples']}"
    )


def responsibility(
    model: Annotated[Path, typer.Option("--model", help="Run directory of `racbf train`.")],
    source: Annotated[
        str,
        typer.Option(
            "--source", help="Data source: av2, nuscenes, csv, scenarionet, commonroad, sim."
        ),
    ],
    path: Annotated[str, typer.Option("--path", help="Log or directory the source reads.")],
    out: Annotated[Path, typer.Option("--out", help="CSV file to write.")],
    theta_max: Annotated[float, typer.Option("--theta-max", help="Pair θ_max, deg.")] = 100.0,
    radius: Annotated[float, typer.Option("--radius", help="Pair radius, m.")] = 30.0,
    all_types: Annotated[
        bool,
        typer.Option(
            "--all-types/--vehicles-only", help="Pairs of any agent types, not only vehicles."
        ),
    ] = False,
    overwrite: OverwriteOption = False,
) -> None:
    """Annotate each pair and step of a log with γ and h.

    One CSV row per interacting pair and step: the agents' types (vehicle,
    pedestrian, cyclist, other), the learned γ, h and the RA-CBF, even-split
    and worst-case constraint values; with --all-types, pairs of pedestrians,
    cyclists and other road users too. A file of a folder
    that cannot be read is skipped with one line; the run then exits 1 saying
    how many. An existing --out is replaced only with --overwrite, and never
    when it is an input (--path, the --model folder or a file in it); a linked
    --out has its target replaced.
    """
    from rich.progress import Progress

    from racbf import atomic
    from racbf.data import load_scenes, pairs
    from racbf.data.skipped import counting
    from racbf.learn.annotate import SceneGamma, annotate, write_csv
    from racbf.learn.deploy import load_gamma_model

    inputs: list[str | Path] = [model, path]
    target = atomic.check_output_file(out, overwrite=overwrite, inputs=inputs)
    with atomic.lock(target):
        predictor = SceneGamma(load_gamma_model(model))
        with counting() as skipped:  # a bad file of a folder is skipped with one line
            scenes = load_scenes(source, path)
        tables = []
        with Progress(transient=True) as bar:
            task = bar.add_task("annotating", total=len(scenes))
            for scene in scenes:
                rows = pairs(
                    scene, theta_max_deg=theta_max, radius=radius, vehicles_only=not all_types
                )
                tables.append(annotate(predictor, scene, rows))
                bar.advance(task)
        atomic.check_output_file(out, overwrite=overwrite, inputs=inputs)  # nothing new there
        count = write_csv(tables, target)
    typer.echo(f"wrote {count} rows for {len(scenes)} scene(s) to {out}")
    skipped.check()  # exit 1 after the output, saying how many files were skipped
