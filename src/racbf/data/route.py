"""The ego's planned route: a polyline with speed limits, and projection onto it."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from racbf.data.polyline_kernel import project_points
from racbf.geometry import arctan2


@dataclass(frozen=True)
class Route:
    """The ego's planned path.

    Attributes:
        points: ``[P, 2]`` polyline (x, y), m, P ≥ 2, consecutive points distinct.
        speed_limits: ``[P]`` legal speed at each point, m/s.
    """

    points: np.ndarray
    speed_limits: np.ndarray

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 2 or self.points.shape[0] < 2:
            raise ValueError(f"route points have shape {self.points.shape}, expected [P>=2, 2]")
        if self.speed_limits.shape != self.points.shape[:1]:
            raise ValueError("route speed_limits must be [P]")

    @cached_property
    def arc_length(self) -> np.ndarray:
        """``[P]`` cumulative length, m."""
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @cached_property
    def curvature(self) -> np.ndarray:
        """``[P]`` |κ| smoothed over ~5 m (polyline joints would otherwise look like kinks)."""
        d = np.gradient(self.points, axis=0)
        heading = np.unwrap(arctan2(d[:, 1], d[:, 0]))
        s = self.arc_length
        kappa = np.abs(np.gradient(heading) / np.maximum(np.gradient(s), 1e-6))
        width = max(1, round(5.0 / max(float(np.median(np.diff(s))), 1e-3)))
        kernel = np.ones(width) / width
        return np.convolve(
            np.pad(kappa, (width // 2, width - 1 - width // 2), mode="edge"), kernel, mode="valid"
        )

    @cached_property
    def _segment_headings(self) -> tuple[np.ndarray, np.ndarray]:
        """Each segment's midpoint arc length ``[P-1]`` and unwrapped heading ``[P-1]``."""
        d = np.diff(self.points, axis=0)
        mid = (self.arc_length[:-1] + self.arc_length[1:]) / 2
        return mid, np.unwrap(arctan2(d[:, 1], d[:, 0]))

    @property
    def heading_knots(self) -> tuple[np.ndarray, np.ndarray]:
        """The knots of :meth:`heading_at`: each segment's midpoint arc length and unwrapped
        heading, ``[P-1]`` each (float64)."""
        return self._segment_headings

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        """``[N]`` unwrapped heading at arc lengths ``s [N]`` (left turns increase it),
        interpolated between segment midpoints and clamped at the route's ends."""
        mid, heading = self._segment_headings
        return np.interp(s, mid, heading)

    @property
    def length(self) -> float:
        return float(self.arc_length[-1])

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest-point projection of ``xy [N, 2]`` onto the polyline.

        Returns:
            s ``[N]`` arc length, lateral ``[N]`` signed offset (left positive), heading ``[N]``
            of the closest segment.
        """
        points, xy = np.asarray(self.points), np.asarray(xy)
        if points.dtype == np.float64 and xy.dtype == np.float64 and xy.ndim == 2:
            # the compiled scan: the same operations point by point, the same numbers
            s, lateral, seg_x, seg_y = project_points(
                np.ascontiguousarray(points), self.arc_length, np.ascontiguousarray(xy)
            )
            return s, lateral, arctan2(seg_y, seg_x)
        return project_dense(self.points, self.arc_length, xy)

    def point_at(self, s: float) -> np.ndarray:
        """``[2]`` point at arc length ``s`` (clamped to the route)."""
        arc = self.arc_length
        return np.array(
            [np.interp(s, arc, self.points[:, 0]), np.interp(s, arc, self.points[:, 1])]
        )


def project_dense(
    points: np.ndarray, arc_length: np.ndarray, xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`Route.project` of ``xy [N, 2]`` onto the polyline ``points [P, 2]`` (cumulative
    lengths ``arc_length [P]``) with numpy arrays: every point against every segment at once
    (``[N, P − 1, 2]`` temporaries); its first closest segment on a tie."""
    a, b = points[:-1], points[1:]
    seg = b - a
    seg_len_sq = np.maximum((seg**2).sum(-1), 1e-12)
    rel = xy[:, None, :] - a[None]  # [N, P-1, 2]
    t = np.clip((rel * seg).sum(-1) / seg_len_sq, 0.0, 1.0)
    closest = a[None] + t[..., None] * seg[None]
    dist_sq = ((xy[:, None, :] - closest) ** 2).sum(-1)
    k = dist_sq.argmin(axis=1)
    rows = np.arange(len(xy))
    seg_k = seg[k]
    rel_k = rel[rows, k]
    cross = seg_k[:, 0] * rel_k[:, 1] - seg_k[:, 1] * rel_k[:, 0]
    lateral = np.sign(cross) * np.sqrt(dist_sq[rows, k])
    s = arc_length[k] + t[rows, k] * np.sqrt(seg_len_sq[k])
    return s, lateral, arctan2(seg_k[:, 1], seg_k[:, 0])
