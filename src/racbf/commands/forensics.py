"""``racbf forensics`` (who caused each crash of a log) and ``racbf plot surface`` (Fig. 3).

Both write into a staging folder next to ``--out`` and publish only at the end (a rename when
``--out`` is new, else file by file), so a failed run leaves ``--out`` as it was.
``--model even-split`` uses γ ≡ 0 instead of a trained run.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer

from racbf.atomic import files_into
from racbf.errors import RacbfError

EVEN_SPLIT = "even-split"


def register(app: typer.Typer) -> None:
    app.command("forensics")(forensics)
    plot = typer.Typer(help="Figures of a trained γ.", no_args_is_help=True)
    plot.command("surface")(surface)
    app.add_typer(plot, name="plot")


def load_gamma(model: str):
    """(GammaFn, VerdictConfig with the run's α and barrier) for ``--model``."""
    from racbf.forensics.verdict import VerdictConfig, even_split, predictor_gamma

    if model == EVEN_SPLIT:
        return even_split, VerdictConfig()
    from racbf.learn.annotate import GammaPredictor

    predictor = GammaPredictor.from_run(model)
    cfg = predictor.config
    return predictor_gamma(predictor), VerdictConfig(alpha=cfg.loss.alpha, barrier=cfg.barrier)


def _progress(enabled: bool):
    from rich.progress import Progress

    return Progress(transient=True, disable=not enabled)


def figure_name(record: dict, index: int) -> str:
    """A file-safe name for a crash figure."""
    raw = f"crash_{index:03d}_{record['scene']}_{record['agents'][0]}_{record['agents'][1]}"
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in raw) + ".png"


def analyze_scenes(scenes: Sequence, gamma_fn, config, rss_config=None, priority="infer",
                   with_rss: bool = True, min_depth: float = 0.0, staging: Path | None = None,
                   progress: bool = True) -> dict:
    """Forensics of every crash in ``scenes``: the ``forensics.json`` content; with ``staging``,
    one figure per crash is written there (and named in the record's ``"figure"``)."""
    from racbf.forensics import analyze_crash, even_split, find_crashes, rss_verdict
    from racbf.forensics.rss import RssConfig
    from racbf.viz.forensics_figure import forensics_figure, save_figure

    rss_config = rss_config or RssConfig()
    records = []
    with _progress(progress) as bar:
        task = bar.add_task("forensics", total=len(scenes))
        for scene in scenes:
            for crash in find_crashes(scene, min_depth=min_depth):
                analysis = analyze_crash(scene, crash, gamma_fn, config)
                even = analyze_crash(scene, crash, even_split, config)
                rss = (rss_verdict(scene, crash, config.window, priority, rss_config)
                       if with_rss else None)
                record = analysis.to_json()
                record["even_split"] = {"culpable": even.culpable, "margin": even.margin,
                                        "violation": dict(zip(even.agents, even.violation,
                                                              strict=True))}
                record["rss"] = None if rss is None else rss.to_json()
                if staging is not None:
                    record["figure"] = figure_name(record, len(records))
                    save_figure(forensics_figure(scene, analysis, rss), staging / record["figure"])
                records.append(record)
            bar.advance(task)
    return {"crashes": records, "num_scenes": len(scenes), "window_s": config.window,
            "rule": "culpable = larger integrated RA-CBF violation Σ[−C_k]₊Δt over the window; "
                    f"'unclear' when margin < {config.unclear_margin:g} or max violation < "
                    f"{config.min_violation:g}"}


def run_forensics(scenes: Sequence, gamma_fn, out: Path, config, progress: bool = True,
                  **options) -> dict:
    """Write ``out/forensics.json`` and one figure per crash, atomically; returns the JSON."""
    with files_into(out) as staging:
        result = analyze_scenes(scenes, gamma_fn, config, staging=staging, progress=progress,
                                **options)
        (staging / "forensics.json").write_text(json.dumps(result, indent=1))
    return result


def forensics(
    model: Annotated[str, typer.Option("--model", help="Run directory of `racbf train`, or "
                                       f"'{EVEN_SPLIT}' for γ ≡ 0.")],
    source: Annotated[str, typer.Option("--source", help="Data source: av2, nuscenes, csv, sim.")],
    path: Annotated[str, typer.Option("--path", help="Log or directory the source reads.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for forensics.json and the figures.")],
    window: Annotated[float, typer.Option(help="Seconds before first contact examined.")] = 3.0,
    unclear_margin: Annotated[float, typer.Option(
        help="Relative margin below which the verdict is 'unclear'.")] = 0.2,
    min_depth: Annotated[float, typer.Option(
        help="Ignore overlaps shallower than this, m (box annotation noise).")] = 0.0,
    priority: Annotated[str, typer.Option(
        help="Right of way for RSS at intersections: 'infer' (a car that stopped yields) or "
             "'same'.")] = "infer",
    rss: Annotated[bool, typer.Option("--rss/--no-rss", help="Add the ad-rss verdict.")] = True,
    progress: Annotated[bool, typer.Option("--progress/--no-progress",
                                           help="Show progress.")] = True,
) -> None:
    """Find the crashes of a log or rollout and judge each with γ and the RA-CBF constraint
    (paper Sec. V-D), beside RSS's verdict: writes OUT/forensics.json and one figure per crash."""
    from dataclasses import replace

    from racbf.data import load_scenes

    if priority not in ("infer", "same"):
        raise RacbfError(f"--priority must be 'infer' or 'same', got {priority!r}")
    gamma_fn, config = load_gamma(model)
    try:
        config = replace(config, window=window, unclear_margin=unclear_margin)
    except ValueError as err:
        raise RacbfError(f"bad forensics option: {err}") from err
    scenes = load_scenes(source, path)
    result = run_forensics(scenes, gamma_fn, out, config, progress=progress, with_rss=rss,
                           priority=None if priority == "same" else "infer", min_depth=min_depth)
    crashes = result["crashes"]
    typer.echo(f"{len(crashes)} crash(es) in {len(scenes)} scene(s)")
    for record in crashes:
        rss_text = "" if record["rss"] is None else f"; RSS: {record['rss']['responsible']}"
        typer.echo(f"  {record['scene']} t={record['time']:.1f}s {record['agents'][0]} × "
                   f"{record['agents'][1]}: {record['culpable']} (margin {record['margin']:.2f})"
                   f"{rss_text}")
    typer.echo(f"wrote {out / 'forensics.json'}")


def plot_surfaces(gamma_fn, out: Path, config=None, scenes: Sequence[str] | None = None,
                  progress: bool = True) -> list[Path]:
    """Fig. 3 surfaces of ``gamma_fn``: OUT/surface_<scene>.png and OUT/surfaces.npz, atomically."""
    import numpy as np

    from racbf.viz.forensics_figure import save_figure
    from racbf.viz.surfaces import (
        SURFACE_SCENES,
        SurfaceConfig,
        responsibility_surface,
        surface_figure,
    )

    config = config or SurfaceConfig()
    names = list(scenes or SURFACE_SCENES)
    arrays = {}
    with files_into(out) as staging, _progress(progress) as bar:
        task = bar.add_task("surfaces", total=len(names) * len(config.speeds))
        for name in names:
            panels = []
            for speed in config.speeds:
                panels.append(responsibility_surface(name, speed, gamma_fn, config))
                bar.advance(task)
            save_figure(surface_figure(panels), staging / f"surface_{name}.png")
            arrays[f"{name}_gamma"] = np.stack([p.gamma for p in panels])
            arrays[f"{name}_xs"], arrays[f"{name}_ys"] = panels[0].xs, panels[0].ys
        arrays["speeds"] = np.asarray(config.speeds, dtype=float)
        np.savez(staging / "surfaces.npz", **arrays)
        written = sorted(Path(out) / item.name for item in staging.iterdir())
    return written


def surface(
    model: Annotated[str, typer.Option("--model", help="Run directory of `racbf train`, or "
                                       f"'{EVEN_SPLIT}'.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the figures.")],
    speeds: Annotated[str, typer.Option(help="Comma-separated speeds, m/s.")] = "0,5,10,15",
    resolution: Annotated[float, typer.Option(help="Grid spacing, m.")] = 1.0,
    half_width: Annotated[float, typer.Option(help="Grid half width, m.")] = 25.0,
    progress: Annotated[bool, typer.Option("--progress/--no-progress",
                                           help="Show progress.")] = True,
) -> None:
    """Responsibility surfaces (paper Fig. 3): γ(ego) over the other car's position for
    several speeds, in a two-lane road and two four-way-intersection scenes."""
    from racbf.viz.surfaces import SurfaceConfig

    try:
        values = tuple(float(v) for v in speeds.split(",") if v.strip())
    except ValueError as err:
        raise RacbfError(f"--speeds: not a comma-separated list of numbers: {speeds!r}") from err
    if not values or resolution <= 0 or half_width <= 0:
        raise RacbfError("--speeds needs at least one value; --resolution and --half-width > 0")
    gamma_fn, _ = load_gamma(model)
    config = SurfaceConfig(speeds=values, resolution=resolution, half_width=half_width)
    written = plot_surfaces(gamma_fn, out, config, progress=progress)
    typer.echo("wrote " + ", ".join(str(p) for p in written))
