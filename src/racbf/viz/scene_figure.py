"""``racbf data show``: one scene's map, boxes and fitted trajectories, and its v, a, ω."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as Patch

from racbf.data.scene import Scene
from racbf.errors import RacbfError
from racbf.geometry import box_corners_np
from racbf.viz.drawing import AGENT_COLOURS, EGO_COLOUR, draw_map
from racbf.viz.forensics_figure import save_figure


def write_figure(scene: Scene, out: Path) -> None:
    """Map, boxes at the middle step and fitted paths (left); v, a, ω over time (right)."""
    fig = Figure(figsize=(15, 9), constrained_layout=True)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
    ax = fig.add_subplot(grid[:, 0])
    draw_map(ax, scene.map)
    draw_agents(ax, scene, scene.num_steps // 2)
    axes = [fig.add_subplot(grid[k, 1]) for k in range(3)]
    draw_profiles(axes, scene)
    fig.suptitle(
        f"{scene.scene_id}: {scene.num_agents} agents, {scene.num_steps} steps of "
        f"{scene.dt:g} s (boxes at t = {scene.timestamps[scene.num_steps // 2]:.1f} s)"
    )
    try:
        save_figure(fig, out)
    except (OSError, ValueError) as err:
        raise RacbfError(f"{out}: cannot write the figure ({err})") from err


def _colour(scene: Scene, k: int) -> str:
    if scene.agent_ids[k] == scene.ego_id:
        return EGO_COLOUR
    return AGENT_COLOURS[scene.agent_types[k]]


def draw_agents(ax, scene: Scene, step: int) -> None:
    """Fitted paths of every agent and its box where valid at ``step``."""
    for k in range(scene.num_agents):
        valid = scene.valid[k]
        colour = _colour(scene, k)
        xy = np.where(valid[:, None], scene.states[k, :, :2], np.nan)
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.0, zorder=2)
        if valid[step]:
            x, y, _, th = scene.states[k, step]
            half = scene.extents[k] / 2
            ax.add_patch(
                Patch(
                    box_corners_np(scene.states[k, step], scene.extents[k]),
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


def draw_profiles(axes, scene: Scene) -> None:
    """Fitted v, a and ω of the vehicles over time (ego in red)."""
    labels = ("v (m/s)", "a (m/s²)", "ω (rad/s)")
    for k in range(scene.num_agents):
        if scene.agent_types[k] != "vehicle":
            continue
        ego = scene.agent_ids[k] == scene.ego_id
        values = (scene.states[k, :, 2], scene.inputs[k, :, 0], scene.inputs[k, :, 1])
        for ax, value in zip(axes, values, strict=True):
            ax.plot(
                scene.timestamps,
                np.where(scene.valid[k], value, np.nan),
                color=EGO_COLOUR if ego else "tab:blue",
                lw=1.6 if ego else 0.6,
                alpha=1.0 if ego else 0.6,
                zorder=3 if ego else 2,
            )
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
