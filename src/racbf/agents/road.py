"""The road of a filter step: a drivable area whose edges give the road-boundary rows.

:class:`Road` holds the boundary of a drivable area (:func:`racbf.control.road.boundary_segments`:
the union of its polygons, cracks between them closed, cut into segments with the road on their
left) and gives the rows of :func:`racbf.control.road.road_rows` for a batch of egos. The backup
flow is the straight one (a road alone knows no route to follow). A road made from a scene also
keeps the scene's lanes, so a learned γ gets its lane features from them.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import numpy as np

from racbf.control.road import RoadConfig, RoadRows, boundary_segments, road_rows, segment_joints
from racbf.data.lanes import LaneIndex
from racbf.data.scene import Scene, SceneMap

#: most polygons and most vertices in all of them accepted by :meth:`Road.from_polygons`
MAX_POLYGONS = 100_000
MAX_VERTICES = 10_000_000

__all__ = ["Road"]


class Road:
    """A drivable area (use :meth:`from_polygons` or :meth:`from_scene`).

    Attributes:
        scene_map: the map it was made from (drivable polygons, and lanes where known).
        segments: ``[S, 2, 2]`` its boundary segments (start, end), m.
        joints: ``[S, 2]`` bool, whether the boundary is convex at each segment's ends.
    """

    def __init__(self, scene_map: SceneMap) -> None:
        self.scene_map = scene_map
        self.segments = boundary_segments(scene_map)
        self.joints = segment_joints(self.segments)

    @classmethod
    def from_polygons(cls, polygons: Sequence[np.ndarray]) -> Road:
        """The union of drivable-area polygons, each ``[K, 2]`` (x, y), m, K ≥ 3.

        ValueError for another shape, a non-finite vertex or more than :data:`MAX_POLYGONS`
        polygons / :data:`MAX_VERTICES` vertices.
        """
        if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
            raise ValueError("Road.from_polygons takes a list of [K, 2] arrays, not one array")
        if len(polygons) > MAX_POLYGONS:
            raise ValueError(f"Road.from_polygons: more than {MAX_POLYGONS} polygons")
        checked, total = [], 0
        for k, polygon in enumerate(polygons):
            shape = np.shape(polygon)
            total += int(np.prod(shape)) if len(shape) else 0
            if total > 2 * MAX_VERTICES:
                raise ValueError(f"Road.from_polygons: more than {MAX_VERTICES} vertices")
            array = np.asarray(polygon, dtype=np.float64)
            if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 3:
                raise ValueError(
                    f"Road.from_polygons: polygon {k} must have shape [K >= 3, 2], "
                    f"got {list(array.shape)}"
                )
            if not np.isfinite(array).all():
                raise ValueError(f"Road.from_polygons: polygon {k} holds a non-finite vertex")
            checked.append(array)
        return cls(SceneMap(drivable_areas=checked))

    @classmethod
    def from_scene(cls, scene: Scene) -> Road:
        """The drivable area (and lanes) of a scene's map; a road without edges when the
        scene has no map."""
        return cls(scene.map if scene.map is not None else SceneMap())

    @cached_property
    def lanes(self) -> LaneIndex:
        """The map's lanes for γ's lane features (nothing found when it has none)."""
        return LaneIndex(self.scene_map)

    def rows(
        self, states: np.ndarray, extents: np.ndarray, horizon: float, config: RoadConfig
    ) -> RoadRows:
        """The road-boundary rows of B egos ``states [B, 4]``, ``extents [B, 2]`` along the
        straight backup flow of ``horizon`` s (:func:`racbf.control.road.road_rows`)."""
        return road_rows(
            states, extents, self.segments, config.alpha, horizon, config, None, self.joints
        )
