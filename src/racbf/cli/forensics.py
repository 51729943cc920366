"""``racbf forensics`` (who caused each crash of a log) and ``racbf plot surface`` (Fig. 3).

``--model even-split`` uses γ ≡ 0 instead of a trained run.
"""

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

EVEN_SPLIT = "even-split"


def register(app: typer.Typer) -> None:
    app.command("forensics")(forensics)
    plot = typer.Typer(help="Figures of a trained γ.", no_args_is_help=True)
    plot.command("surface")(surface)
    app.add_typer(plot, name="plot")


def forensics(
    model: Annotated[
        str,
        typer.Option(
            "--model", help=f"Run directory of `racbf train`, or '{EVEN_SPLIT}' for γ ≡ 0."
        ),
    ],
    source: Annotated[
        str,
        typer.Option(
            "--source", help="Data source: av2, nuscenes, csv, scenarionet, commonroad, sim."
        ),
    ],
    path: Annotated[str, typer.Option("--path", help="Log or directory the source reads.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for forensics.json and the figures.")],
    window: Annotated[
        float | None, typer.Option(help="Seconds before first contact examined.", show_default="3")
    ] = None,
    unclear_margin: Annotated[
        float | None,
        typer.Option(
            help="Relative margin below which the verdict is 'unclear'.", show_default="0.2"
        ),
    ] = None,
    min_depth: Annotated[
        float | None,
        typer.Option(
            help="Ignore overlaps shallower than this, m (box annotation noise).", show_default="0"
        ),
    ] = None,
    priority: Annotated[
        str | None,
        typer.Option(
            help="Right of way for RSS at intersections: 'infer' (a car that stopped yields) or "
            "'same'.",
            show_default="infer",
        ),
    ] = None,
    rss: Annotated[
        bool | None,
        typer.Option("--rss/--no-rss", help="Add the ad-rss verdict.", show_default="on"),
    ] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Show progress.")
    ] = True,
    record: RecordOption = None,
    config: ConfigOption = None,
    overwrite: OverwriteOption = False,
) -> None:
    """Find the crashes of a log and judge who was culpable.

    Each crash of a log or rollout is judged with γ and the RA-CBF constraint
    (paper Sec. V-D), beside RSS's verdict: writes OUT/forensics.json, one
    figure per crash and OUT/config.yaml (and, with --record, a Rerun
    recording of the scenes and of each crash's γ and constraint traces).
    """
    from racbf import atomic
    from racbf.data import load_scenes
    from racbf.pipelines.forensics import (
        ForensicsConfig,
        load_gamma,
        run_forensics,
        with_model,
        write_recording,
    )

    cfg = override(
        load_or_default(ForensicsConfig, config),
        "options",
        with_rss=rss,
        priority=priority,
        min_depth=min_depth,
    )
    cfg = override(
        cfg,
        "options",
        verdict=None
        if window is None and unclear_margin is None
        else {
            k: v
            for k, v in (("window", window), ("unclear_margin", unclear_margin))
            if v is not None
        },
    )
    model_path = None if model == EVEN_SPLIT else Path(model)
    check_record(record, out, overwrite, [model_path, path])
    with atomic.output_dir(out, overwrite=overwrite, inputs=[model_path, path]) as staging:
        gamma_fn, model_verdict = load_gamma(model)
        cfg = with_model(cfg, model_verdict)
        scenes = load_scenes(source, path)
        result = run_forensics(scenes, gamma_fn, cfg, staging, progress=progress)
        if record is not None:
            write_recording(scenes, result, record)
    crashes = result["crashes"]
    typer.echo(f"{len(crashes)} crash(es) in {len(scenes)} scene(s)")
    for crash in crashes:
        rss_text = "" if crash["rss"] is None else f"; RSS: {crash['rss']['responsible']}"
        typer.echo(
            f"  {crash['scene']} t={crash['time']:.1f}s {crash['agents'][0]} × "
            f"{crash['agents'][1]}: {crash['culpable']} (margin {crash['margin']:.2f})"
            f"{rss_text}"
        )
    typer.echo(f"wrote {out / 'forensics.json'}")


def surface(
    model: Annotated[
        str, typer.Option("--model", help=f"Run directory of `racbf train`, or '{EVEN_SPLIT}'.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Folder for the figures.")],
    speeds: Annotated[
        str | None, typer.Option(help="Comma-separated speeds, m/s.", show_default="0,5,10,15")
    ] = None,
    resolution: Annotated[
        float | None,
        typer.Option(help="Grid spacing, m; at most 500000 grid points a panel.", show_default="1"),
    ] = None,
    half_width: Annotated[
        float | None, typer.Option(help="Grid half width, m.", show_default="25")
    ] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Show progress.")
    ] = True,
    config: ConfigOption = None,
    overwrite: OverwriteOption = False,
) -> None:
    """Draw responsibility surfaces (paper Fig. 3).

    γ(ego) over the other car's position for several speeds, in a two-lane
    road and two four-way-intersection scenes; DIR/config.yaml beside the
    figures.
    """
    from racbf import atomic
    from racbf.pipelines.forensics import load_gamma
    from racbf.pipelines.surfaces import plot_surfaces
    from racbf.viz.surfaces import SurfaceConfig

    values = None
    if speeds is not None:
        try:
            values = [float(v) for v in speeds.split(",") if v.strip()]
        except ValueError as err:
            raise RacbfError(
                f"--speeds: not a comma-separated list of numbers: {speeds!r}"
            ) from err
        if not values:
            raise RacbfError("--speeds needs at least one value")
    cfg = override(
        load_or_default(SurfaceConfig, config),
        "options",
        speeds=values,
        resolution=resolution,
        half_width=half_width,
    )
    model_path = None if model == EVEN_SPLIT else Path(model)
    with atomic.output_dir(out, overwrite=overwrite, inputs=[model_path]) as staging:
        gamma_fn, verdict = load_gamma(model)
        written = plot_surfaces(gamma_fn, staging, cfg, progress=progress, verdict=verdict)
    typer.echo("wrote " + ", ".join(str(out / p.name) for p in written))
