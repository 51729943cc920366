"""The one home of map and box drawing (matplotlib axes), used by every figure.

:func:`draw_map` draws drivable areas, crossings, lane boundaries and lane centrelines with
their direction of travel; :func:`box_patch` an agent's oriented box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Polygon

from racbf.data.scene import SceneMap
from racbf.geometry import box_corners_np

AGENT_COLOURS = {
    "vehicle": "tab:blue",
    "pedestrian": "tab:green",
    "cyclist": "tab:orange",
    "other": "tab:gray",
}
EGO_COLOUR = "tab:red"


@dataclass(frozen=True)
class MapStyle:
    """Colours of :func:`draw_map` (matplotlib colour specs; None: not drawn)."""

    area: str | None = "0.82"
    area_edge: str = "none"
    crossing: str | None = "0.55"
    boundary: str | None = "white"
    boundary_style: str = "-"
    centerline: str | None = None
    direction: str | None = None  # arrows along centrelines (direction of travel)


DATA_STYLE = MapStyle(centerline="0.6", direction="0.45")
FIGURE_STYLE = MapStyle(
    area="0.92", area_edge="0.8", crossing=None, boundary="0.65", boundary_style="--"
)
ANIMATION_STYLE = MapStyle(area="#dddddd", crossing=None, boundary=None, centerline="#bbbbbb")


def draw_map(ax: Axes, scene_map: SceneMap | None, style: MapStyle = DATA_STYLE) -> None:
    """Drivable areas, crossings (hatched), lane boundaries, and centrelines (with an arrow
    in the direction of travel every ~20 m) of ``scene_map``; nothing without a map."""
    if scene_map is None:
        return
    if style.area is not None:
        for area in scene_map.drivable_areas:
            ax.add_patch(
                Polygon(
                    area[:, :2], closed=True, fc=style.area, ec=style.area_edge, lw=0.5, zorder=0
                )
            )
    if style.crossing is not None:
        for crossing in scene_map.crossings:
            ax.add_patch(
                Polygon(
                    crossing[:, :2],
                    closed=True,
                    fc="none",
                    ec=style.crossing,
                    hatch="///",
                    lw=0.5,
                    zorder=1,
                )
            )
    for lane in scene_map.lanes:
        if style.boundary is not None:
            for line in (lane.left_boundary, lane.right_boundary):
                if line is not None and len(line) >= 2:
                    ax.plot(
                        line[:, 0],
                        line[:, 1],
                        color=style.boundary,
                        lw=0.7,
                        ls=style.boundary_style,
                        zorder=1,
                    )
        center = lane.centerline
        if style.centerline is not None and len(center) >= 2:
            ax.plot(center[:, 0], center[:, 1], color=style.centerline, lw=0.5, ls="--", zorder=1)
        if style.direction is not None and len(center) >= 2:
            _direction_arrows(ax, center[:, :2], style.direction)


def _direction_arrows(ax: Axes, line: np.ndarray, colour: str, every_m: float = 20.0) -> None:
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1.0:
        return
    for at in np.arange(min(every_m / 2, s[-1] / 2), s[-1], every_m):
        k = min(int(np.searchsorted(s, at, side="right")) - 1, len(seg) - 1)
        if seg[k] <= 0:
            continue
        d = (line[k + 1] - line[k]) / seg[k]
        p = line[k] + d * (at - s[k])
        ax.annotate(
            "",
            xy=p + 1.2 * d,
            xytext=p - 1.2 * d,
            zorder=1,
            arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 0.6},
        )


def box_patch(state: np.ndarray, extent: np.ndarray, **style: object) -> Polygon:
    """The oriented box of an agent at ``state [4]`` with ``extent [2]`` as a patch."""
    return Polygon(box_corners_np(state, extent), closed=True, **style)  # type: ignore[arg-type]
