"""Which lane an agent drives in: its lane's direction of travel and its offset from the centreline.

The paper filters pairs by relative heading (θ_max = 100°) because its γ knows nothing of lane
directions. :class:`LaneIndex` gives the learned γ that knowledge (``model: {lane_features:
true}``, :mod:`racbf.learn.features`): each agent pose is matched to the lane centreline point
that is near it (≤ ``max_offset_m``) *and* runs roughly its way (≤ ``max_angle_deg`` between
the agent's heading and the lane's direction), minimising ``distance / max_offset_m +
(1 − cos Δθ)``. A car on the wrong side of the road, or a pedestrian crossing, matches no lane
(``found`` False) rather than the nearest lane of the opposite direction.

Centrelines are resampled every ``spacing_m`` metres and searched with a k-d tree
(:class:`scipy.spatial.cKDTree`), so a query costs O(log points), whatever the map's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racbf.data.scene import SceneMap
from racbf.geometry import wrap_angle

_CANDIDATES = 16  # nearest resampled points examined per query


@dataclass(frozen=True)
class LaneMatch:
    """Lane matches of N poses.

    Attributes:
        found: ``[N]`` bool, a lane runs the pose's way within reach.
        heading: ``[N]`` lane direction at the match, rad (the pose's own heading where not
            found, so that lane-frame features fall back to the agent's frame).
        lateral: ``[N]`` signed offset of the pose from the centreline, m, left positive (0
            where not found).
        lane: ``[N]`` int64 index into ``SceneMap.lanes`` (−1 where not found).
    """

    found: np.ndarray
    heading: np.ndarray
    lateral: np.ndarray
    lane: np.ndarray


class LaneIndex:
    """Nearest same-direction lane of poses on one map.

    Args:
        scene_map: the map (None or one without lanes: nothing is ever found).
        spacing_m: resampling step of the centrelines.
        max_offset_m: farthest centreline point a pose may match (about a lane width).
        max_angle_deg: largest angle between the pose's heading and the lane direction.
    """

    def __init__(
        self,
        scene_map: SceneMap | None,
        spacing_m: float = 1.0,
        max_offset_m: float = 3.0,
        max_angle_deg: float = 60.0,
    ) -> None:
        self.spacing_m, self.max_offset_m = spacing_m, max_offset_m
        self.cos_max = float(np.cos(np.deg2rad(max_angle_deg)))
        points, headings, owners = [], [], []
        lanes = [] if scene_map is None else scene_map.lanes
        for k, lane in enumerate(lanes):
            p, h = _resample(np.asarray(lane.centerline, dtype=np.float64), spacing_m)
            points.append(p)
            headings.append(h)
            owners.append(np.full(len(h), k, dtype=np.int64))
        self.points = np.concatenate(points) if points else np.zeros((0, 2))
        self.headings = np.concatenate(headings) if headings else np.zeros(0)
        self.owners = np.concatenate(owners) if owners else np.zeros(0, dtype=np.int64)
        self._tree = None
        if len(self.points):
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.points)

    def locate(self, xy: np.ndarray, heading: np.ndarray) -> LaneMatch:
        """Match poses ``xy [N, 2]``, ``heading [N]`` (rad) -> :class:`LaneMatch`."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        heading = np.asarray(heading, dtype=np.float64).reshape(-1)
        n = xy.shape[0]
        found = np.zeros(n, dtype=bool)
        lane_heading, lateral = heading.copy(), np.zeros(n)
        lane = np.full(n, -1, dtype=np.int64)
        if self._tree is None or n == 0:
            return LaneMatch(found, lane_heading, lateral, lane)
        k = min(_CANDIDATES, len(self.points))
        reach = self.max_offset_m + self.spacing_m  # a resampled point within reach of the line
        dist, idx = self._tree.query(xy, k=k, distance_upper_bound=reach)
        dist, idx = dist.reshape(n, k), idx.reshape(n, k)
        present = idx < len(self.points)
        safe = np.where(present, idx, 0)
        cos = np.cos(wrap_angle(heading[:, None] - self.headings[safe]))
        # distance to the centreline (not to the sampled point): the offset across its tangent
        rel = xy[:, None, :] - self.points[safe]
        normal_x, normal_y = -np.sin(self.headings[safe]), np.cos(self.headings[safe])
        across = rel[..., 0] * normal_x + rel[..., 1] * normal_y
        ok = present & (cos >= self.cos_max) & (np.abs(across) <= self.max_offset_m)
        cost = np.where(ok, np.abs(across) / self.max_offset_m + (1.0 - cos), np.inf)
        best = cost.argmin(axis=1)
        rows = np.arange(n)
        found = np.isfinite(cost[rows, best])
        pick = safe[rows, best]
        lane_heading = np.where(found, self.headings[pick], heading)
        lateral = np.where(found, across[rows, best], 0.0)
        lane = np.where(found, self.owners[pick], -1)
        return LaneMatch(found, lane_heading, lateral, lane)


def _resample(line: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ≤ ``spacing`` m along polyline ``line [P, 2]`` and the direction of the
    segment each lies on -> ``[M, 2]``, ``[M]`` (empty for a line with no length)."""
    seg = np.diff(line, axis=0) if line.shape[0] >= 2 else np.zeros((0, 2))
    length = np.hypot(seg[:, 0], seg[:, 1])
    keep = length > 1e-9
    seg, start, length = seg[keep], line[:-1][keep], length[keep]
    if not len(length):
        return np.zeros((0, 2)), np.zeros(0)
    count = np.maximum(1, np.ceil(length / spacing).astype(np.int64))
    owner = np.repeat(np.arange(len(length)), count)
    first = np.cumsum(count) - count
    frac = (np.arange(owner.shape[0]) - first[owner] + 0.5) / count[owner]
    points = start[owner] + frac[:, None] * seg[owner]
    return points, np.arctan2(seg[owner, 1], seg[owner, 0])
