"""The drivable region of a map: the union of its drivable polygons, with the cracks between
adjacent polygons closed.

Maps give the drivable area as many polygons (a lane's polygon, a lanelet, a buffered Waymo
centreline, a highway-env lane). Their union is not the road surface: adjacent polygons that do
not quite meet leave thin cracks between lanes (on the shared ScenarioNet files 234 of the 322
nuScenes holes and 397 of the 453 Waymo holes are narrower than 1 m; mean width 2·area /
perimeter), and every crack is an "edge" inside the road. A road-boundary CBF facing such an
edge steers the car off the real road to keep off a crack, and an off-road check counts a box
over one. So the region is the union *closed* by :data:`GAP_M`: grown by half of it and shrunk
back (mitred joins, so straight edges and convex corners stay where they are), which fills
every gap narrower than :data:`GAP_M` — no car fits through one — and moves no edge of the
road itself. Both the closed-loop off-road check (:func:`racbf.sim.metrics.drivable_area`) and
the road-boundary rows (:func:`racbf.control.road.boundary_segments`) use this one region.
"""

from __future__ import annotations

import shapely

from racbf.data.scene import SceneMap

GAP_M = 1.0  # cracks between drivable polygons narrower than this are closed, m


def drivable_region(scene_map: SceneMap | None, gap: float = GAP_M) -> shapely.Geometry | None:
    """Union of ``scene_map``'s drivable polygons with gaps narrower than ``gap`` m closed;
    None without any polygon of three or more points."""
    polygons = [
        shapely.make_valid(shapely.Polygon(p))
        for p in (scene_map.drivable_areas if scene_map is not None else [])
        if len(p) >= 3
    ]
    if not polygons:
        return None
    area = shapely.union_all(polygons)
    if gap > 0:
        area = area.buffer(gap / 2, join_style="mitre").buffer(-gap / 2, join_style="mitre")
    return area
