"""``racbf data prepare`` and ``racbf data show``: real or simulated traffic -> prepared data.

    racbf data prepare --source av2 --path ../shared/data/av2 --out runs/av2
    racbf data prepare --source commonroad --path ../shared/data/commonroad --out runs/cr --workers 2
    racbf data show --source av2 --path ../shared/data/av2/sensor --out fits.png

Source options go through ``-o KEY=VALUE`` (values parsed as YAML), e.g. ``-o subset=all``,
``-o version=v1.0-trainval`` (nuscenes) or ``-o window_s=0`` (any source: no windows).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from racbf.errors import RacbfError

SOURCE_HELP = "data source: av2, nuscenes, scenarionet, commonroad, csv or sim"
OPTION_HELP = "source option KEY=VALUE (YAML value), repeatable"


def register(app: typer.Typer) -> None:
    sub = typer.Typer(
        help="Load, fit and prepare driving data (paper Sec. V-B).", no_args_is_help=True
    )
    app.add_typer(sub, name="data")

    @sub.command("prepare")
    def prepare(
        out: Annotated[Path, typer.Option("--out", help="prepared dataset directory to create")],
        source: Annotated[str, typer.Option("--source", help=SOURCE_HELP)] = "sim",
        path: Annotated[str | None, typer.Option("--path", help="dataset file or folder")] = None,
        option: Annotated[
            list[str] | None, typer.Option("--option", "-o", help=OPTION_HELP)
        ] = None,
        theta_max: Annotated[
            float, typer.Option(help="θ_max: largest heading difference, deg")
        ] = 100.0,
        radius: Annotated[float, typer.Option(help="largest centre distance of a pair, m")] = 30.0,
        all_types: Annotated[
            bool, typer.Option(help="pairs of any agent types, not only vehicles")
        ] = False,
        fit_degree: Annotated[int, typer.Option(help="Bézier degree of the fits")] = 3,
        fit_window: Annotated[float, typer.Option(help="sliding fit window, s")] = 2.0,
        overwrite: Annotated[
            bool, typer.Option(help="replace an existing --out directory")
        ] = False,
        workers: Annotated[
            int, typer.Option("--workers", help="recordings prepared at once (Ray above 1)")
        ] = 1,
        ray_address: Annotated[
            str | None, typer.Option("--ray-address", help="existing Ray cluster")
        ] = None,
    ) -> None:
        """Fit states and inputs of a source and find its pairs.

        Loads SOURCE, fits states and inputs, finds the interacting pairs and
        writes --out atomically (D/scenes/*.npz, D/summary.json). Recordings
        (files, logs) are prepared one by one, WORKERS at a time; an interrupted
        run resumes when the same command is run again. A recording of a folder
        that cannot be read is skipped with one line; the run then exits 1
        saying how many.
        """
        from racbf.data.skipped import counting
        from racbf.pipelines.prepare import run_prepare

        fit = fit_config(fit_degree, fit_window)
        pairs_options = {
            "theta_max_deg": theta_max,
            "radius": radius,
            "vehicles_only": not all_types,
        }
        with counting() as skipped:  # a bad recording of a folder is skipped with one line
            summary = run_prepare(
                source,
                path,
                out,
                parse_options(option or []),
                fit,
                pairs_options,
                overwrite,
                workers=workers,
                ray_address=ray_address,
                note=lambda message: typer.echo(message, err=True),
            )
        typer.echo(
            f"prepared {out}: {summary['scenes']} scenes, {summary['agents']} agents, "
            f"{summary['pairs']} pairs, {summary['seconds']:.1f} s of driving"
        )
        skipped.check()  # exit 1 after the output, saying how many recordings were skipped

    @sub.command("show")
    def show(
        out: Annotated[Path, typer.Option("--out", help="image file to write (.png)")],
        source: Annotated[str, typer.Option("--source", help=SOURCE_HELP)] = "sim",
        path: Annotated[str | None, typer.Option("--path", help="dataset file or folder")] = None,
        scene: Annotated[int, typer.Option("--scene", help="index of the scene to draw")] = 0,
        option: Annotated[
            list[str] | None, typer.Option("--option", "-o", help=OPTION_HELP)
        ] = None,
        fit_degree: Annotated[int, typer.Option(help="Bézier degree of the fits")] = 3,
        fit_window: Annotated[float, typer.Option(help="sliding fit window, s")] = 2.0,
    ) -> None:
        """Draw one scene: map, boxes and fitted trajectories.

        The map shows lanes with their direction of travel; the panels beside it
        the fitted v, a and ω of each agent. A recording of a folder that cannot
        be read is skipped with one line (--scene counts the others); the run then
        exits 1 saying how many.
        """
        from racbf.data.skipped import counting
        from racbf.pipelines.prepare import load
        from racbf.viz.scene_figure import write_figure

        if out.suffix.lower() != ".png":
            raise RacbfError(f"--out {out}: expected a .png file")
        if out.is_dir():
            raise RacbfError(f"--out {out}: is a folder, expected a .png file")
        fit = fit_config(fit_degree, fit_window)
        with counting() as skipped:  # a bad recording of a folder is skipped with one line
            scenes = load(source, path, parse_options(option or []), fit)
        if not 0 <= scene < len(scenes):
            raise RacbfError(f"--scene {scene}: the source has {len(scenes)} scene(s)")
        write_figure(scenes[scene], out)
        typer.echo(f"wrote {out} (scene {scenes[scene].scene_id})")
        skipped.check()  # exit 1 after the figure, saying how many recordings were skipped


def parse_options(items: list[str]) -> dict:
    """``KEY=VALUE`` strings -> dict (values parsed as YAML with the config files' loader and
    bounds, :func:`racbf.config.parse_yaml`)."""
    from racbf.config import parse_yaml

    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise RacbfError(f"--option {item[:80]!r}: expected KEY=VALUE")
        key = key.strip()
        options[key] = parse_yaml(value, f"-o {key[:80]}") if value.strip() else None
    return options


def fit_config(degree: int, window_s: float):
    """The :class:`~racbf.data.fitting.FitConfig` of ``--fit-degree`` / ``--fit-window``."""
    from racbf.data.fitting import FitConfig

    if degree < 1:
        raise RacbfError(f"--fit-degree must be at least 1 (degree 0 gives v ≡ 0), got {degree}")
    try:
        return FitConfig(degree=degree, window_s=window_s)
    except ValueError as err:
        raise RacbfError(f"--fit-window: {err}") from err
