"""``racbf data prepare`` and ``racbf data show``: real or simulated traffic -> prepared data.

    racbf data prepare --source av2 --path ../shared/data/av2 --out runs/av2
    racbf data show --source av2 --path ../shared/data/av2/sensor --out fits.png

Source options go through ``-o KEY=VALUE`` (values parsed as YAML), e.g. ``-o subset=all``,
``-o version=v1.0-trainval`` (nuscenes) or ``-o scene_length_s=20`` (csv).
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path
from typing import Annotated

import typer

from racbf.errors import RacbfError

SOURCE_HELP = "data source: av2, nuscenes, csv or sim"
OPTION_HELP = "source option KEY=VALUE (YAML value), repeatable"
COLOURS = {
    "vehicle": "tab:blue",
    "pedestrian": "tab:green",
    "cyclist": "tab:orange",
    "other": "tab:gray",
}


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
    ) -> None:
        """Load SOURCE, fit states and inputs, find pairs, write --out atomically."""
        from racbf.data.fitting import FitConfig

        fit = FitConfig(degree=fit_degree, window_s=fit_window)
        pairs_options = {
            "theta_max_deg": theta_max,
            "radius": radius,
            "vehicles_only": not all_types,
        }
        summary = run_prepare(
            source, path, out, parse_options(option or []), fit, pairs_options, overwrite
        )
        typer.echo(
            f"prepared {out}: {summary['scenes']} scenes, {summary['agents']} agents, "
            f"{summary['pairs']} pairs, {summary['seconds']:.1f} s"
        )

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
        """Draw the map, boxes and fitted trajectories of one scene, and its v, a, ω."""
        from racbf.data.fitting import FitConfig

        scenes = load(source, path, parse_options(option or []), FitConfig(fit_degree, fit_window))
        if not 0 <= scene < len(scenes):
            raise RacbfError(f"--scene {scene}: the source has {len(scenes)} scene(s)")
        write_figure(scenes[scene], out)
        typer.echo(f"wrote {out} (scene {scenes[scene].scene_id})")


def parse_options(items: list[str]) -> dict:
    """``KEY=VALUE`` strings -> dict (values parsed with yaml.safe_load)."""
    import yaml

    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise RacbfError(f"--option {item!r}: expected KEY=VALUE")
        try:
            options[key.strip()] = yaml.safe_load(value) if value.strip() else None
        except yaml.YAMLError as err:
            raise RacbfError(
                f"--option {item!r}: bad value ({' '.join(str(err).split())})"
            ) from err
    return options


def load(source: str, path: str | None, options: dict, fit) -> list:
    """Scenes of ``source``; the fit config goes to sources that take one."""
    from importlib import import_module

    from racbf.data import SOURCES, load_scenes

    if source in SOURCES and "fit" not in options:
        module, name = SOURCES[source].split(":")
        try:
            takes_fit = "fit" in inspect.signature(getattr(import_module(module), name)).parameters
        except ImportError:
            takes_fit = False  # load_scenes reports the missing source
        if takes_fit:
            options = {**options, "fit": fit}
    scenes = load_scenes(source, path, **options)
    if not scenes:
        raise RacbfError(f"{path}: the {source} source found no scenes")
    return scenes


def run_prepare(source, path, out, options, fit, pairs_options, overwrite) -> dict:
    """Load with a spinner, then pairs + writing with a progress bar."""
    from dataclasses import asdict

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn

    from racbf.data import save_prepared

    columns = (SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, transient=True) as progress:
        task = progress.add_task(f"loading {source} scenes", total=None)
        scenes = load(source, path, options, fit)
        progress.update(task, description="pairs + writing", total=len(scenes), completed=0)
        return save_prepared(
            scenes,
            out,
            source=source,
            path=path,
            options={**options, "fit": asdict(fit)},
            pairs_options=pairs_options,
            overwrite=overwrite,
            on_scene=lambda _: progress.advance(task),
        )


def write_figure(scene, out: Path) -> None:
    """Map, boxes at the middle step and fitted paths (left); v, a, ω over time (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(15, 9), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
    ax = fig.add_subplot(grid[:, 0])
    draw_map(ax, scene)
    draw_agents(ax, scene, scene.num_steps // 2)
    axes = [fig.add_subplot(grid[k, 1]) for k in range(3)]
    draw_profiles(axes, scene)
    fig.suptitle(
        f"{scene.scene_id}: {scene.num_agents} agents, {scene.num_steps} steps of "
        f"{scene.dt:g} s (boxes at t = {scene.timestamps[scene.num_steps // 2]:.1f} s)"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp{out.suffix}")
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, out)
    except (OSError, ValueError) as err:
        tmp.unlink(missing_ok=True)
        raise RacbfError(f"{out}: cannot write the figure ({err})") from err
    finally:
        plt.close(fig)


def draw_map(ax, scene) -> None:
    """Drivable areas (grey), crossings (hatched), lane boundaries or centrelines (white)."""
    from matplotlib.patches import Polygon as Patch

    if scene.map is None:
        return
    for area in scene.map.drivable_areas:
        ax.add_patch(Patch(area[:, :2], closed=True, fc="0.82", ec="none", zorder=0))
    for crossing in scene.map.crossings:
        ax.add_patch(
            Patch(crossing[:, :2], closed=True, fc="none", ec="0.55", hatch="///", lw=0.5, zorder=1)
        )
    for lane in scene.map.lanes:
        lines = [b for b in (lane.left_boundary, lane.right_boundary) if b is not None]
        for line in lines or [lane.centerline]:
            ax.plot(line[:, 0], line[:, 1], color="white", lw=0.8, zorder=1)


def draw_agents(ax, scene, step: int) -> None:
    """Fitted paths of every agent and its box where valid at ``step``."""
    import numpy as np
    from matplotlib.patches import Polygon as Patch

    for k in range(scene.num_agents):
        valid = scene.valid[k]
        colour = "tab:red" if scene.agent_ids[k] == "ego" else COLOURS[scene.agent_types[k]]
        xy = np.where(valid[:, None], scene.states[k, :, :2], np.nan)
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.0, zorder=2)
        if valid[step]:
            x, y, _, th = scene.states[k, step]
            half = scene.extents[k] / 2
            corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * half
            rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            ax.add_patch(
                Patch(
                    corners @ rot.T + [x, y],
                    closed=True,
                    fc=colour,
                    ec="k",
                    lw=0.5,
                    alpha=0.8,
                    zorder=3,
                )
            )
            ax.plot(
                [x, x + half[0] * np.cos(th)], [y, y + half[0] * np.sin(th)], "k-", lw=0.6, zorder=4
            )
    pts = scene.states[..., :2][scene.valid]
    low, high = pts.min(0) - 10, pts.max(0) + 10
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_profiles(axes, scene) -> None:
    """Fitted v, a and ω of the vehicles over time (ego in red)."""
    import numpy as np

    labels = ("v (m/s)", "a (m/s²)", "ω (rad/s)")
    for k in range(scene.num_agents):
        if scene.agent_types[k] != "vehicle":
            continue
        ego = scene.agent_ids[k] == "ego"
        values = (scene.states[k, :, 2], scene.inputs[k, :, 0], scene.inputs[k, :, 1])
        for ax, value in zip(axes, values, strict=True):
            ax.plot(
                scene.timestamps,
                np.where(scene.valid[k], value, np.nan),
                color="tab:red" if ego else "tab:blue",
                lw=1.6 if ego else 0.6,
                alpha=1.0 if ego else 0.6,
                zorder=3 if ego else 2,
            )
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
