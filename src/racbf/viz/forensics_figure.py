"""One figure per crash, laid out like the paper's Fig. 2 (Sec. V-D).

Left to right: the scene and both trajectories over the window; the inputs (a, ω) of both
agents; their responsibilities γ; their RA-CBF constraint values (eq. 8), negative = violated.
Matplotlib's object API with the Agg canvas, so no display is needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from racbf import atomic
from racbf.data.scene import Scene
from racbf.forensics.rss import RssVerdict
from racbf.forensics.verdict import CrashAnalysis
from racbf.geometry import box_corners_np
from racbf.viz.drawing import FIGURE_STYLE, draw_map

COLORS = ("tab:blue", "tab:red")
_VIEW_MARGIN = 8.0  # m around the trajectories


def _scene_panel(ax, scene: Scene, analysis: CrashAnalysis) -> None:
    crash = analysis.crash
    agents = (crash.agent_a, crash.agent_b)
    draw_map(ax, scene.map, FIGURE_STYLE)
    t_c = crash.step
    for k in range(scene.num_agents):
        if k not in agents and scene.valid[k, t_c]:
            ax.add_patch(
                Polygon(
                    box_corners_np(scene.states[k, t_c], scene.extents[k]),
                    facecolor="0.6",
                    edgecolor="0.4",
                    lw=0.5,
                )
            )
    steps = np.append(analysis.steps, t_c)
    points = []
    for k, agent, color in zip((0, 1), agents, COLORS, strict=True):
        path = scene.states[agent, steps, :2]
        points.append(path)
        ax.plot(path[:, 0], path[:, 1], color=color, lw=1.5, label=analysis.agents[k])
        ax.add_patch(
            Polygon(
                box_corners_np(scene.states[agent, steps[0]], scene.extents[agent]),
                facecolor=color,
                alpha=0.25,
                edgecolor=color,
            )
        )
        ax.add_patch(
            Polygon(
                box_corners_np(scene.states[agent, t_c], scene.extents[agent]),
                facecolor="none",
                edgecolor=color,
                lw=1.5,
            )
        )
    pts = np.concatenate(points)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    half = 0.5 * float((pts.max(0) - pts.min(0)).max()) + _VIEW_MARGIN
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("scene (faded: window start, outline: contact)", fontsize=9)
    ax.legend(fontsize=8, loc="best")


def _series_panels(axes, analysis: CrashAnalysis) -> None:
    t = analysis.times
    ax_u, ax_g, ax_c = axes
    ax_w = ax_u.twinx()
    for k, (name, color) in enumerate(zip(analysis.agents, COLORS, strict=True)):
        ax_u.plot(t, analysis.inputs[:, k, 0], color=color, label=f"a, {name}")
        ax_w.plot(t, analysis.inputs[:, k, 1], color=color, ls="--", label=f"ω, {name}")
        ax_g.plot(t, analysis.gamma[:, k], color=color, label=f"γ({name})")
        ax_c.plot(t, analysis.constraint[:, k], color=color, label=name)
        ax_c.fill_between(
            t,
            analysis.constraint[:, k],
            0.0,
            where=analysis.constraint[:, k] < 0,
            color=color,
            alpha=0.15,
        )
    ax_u.set_ylabel("a [m/s²] (solid)")
    ax_w.set_ylabel("ω [rad/s] (dashed)")
    ax_u.set_title("inputs", fontsize=9)
    ax_g.set_ylabel("γ")
    ax_g.set_title("responsibility allocation", fontsize=9)
    ax_c.axhline(0.0, color="k", lw=0.8)
    ax_c.set_ylabel("RA-CBF constraint (eq. 8)")
    ax_c.set_title(
        f"constraint values (violation: {analysis.agents[0]} "
        f"{analysis.violation[0]:.2f}, {analysis.agents[1]} "
        f"{analysis.violation[1]:.2f})",
        fontsize=9,
    )
    for ax in axes:
        ax.set_xlabel("time to first contact [s]")
        ax.grid(alpha=0.3)
    ax_u.legend(fontsize=7, loc="upper left")
    ax_g.legend(fontsize=8)
    ax_c.legend(fontsize=8)


def forensics_figure(
    scene: Scene, analysis: CrashAnalysis, rss: RssVerdict | None = None
) -> Figure:
    """The four-panel figure of one crash (paper Fig. 2 layout)."""
    fig = Figure(figsize=(17, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 4, gridspec_kw={"width_ratios": [1.3, 1, 1, 1]})
    _scene_panel(axes[0], scene, analysis)
    if len(analysis.steps):
        _series_panels(axes[1:], analysis)
    a, b = analysis.agents
    verdict = (
        analysis.culpable if analysis.culpable == "unclear" else f"{analysis.culpable} culpable"
    )
    rss_text = (
        ""
        if rss is None
        else (f"  |  RSS: {rss.responsible}" + (" responsible" if rss.applicable else ""))
    )
    fig.suptitle(
        f"{scene.scene_id}: {a} × {b}, first contact at t = {analysis.crash.time:.1f} s "
        f"—  {verdict} (margin {analysis.margin:.2f}){rss_text}",
        fontsize=11,
    )
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG atomically (:func:`racbf.atomic.output_file`)."""
    with atomic.output_file(path) as tmp, open(tmp, "wb") as handle:
        fig.savefig(handle, dpi=dpi, format="png")
    return Path(path)
