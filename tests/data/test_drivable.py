"""The drivable region: cracks between polygons closed, the road's own edges kept."""

import numpy as np
import shapely

from racbf.control.road import boundary_segments
from racbf.data.drivable import GAP_M, drivable_region
from racbf.data.scene import SceneMap
from racbf.sim.metrics import drivable_area, off_road_flags


def lane(y0: float, y1: float) -> np.ndarray:
    return np.array([[0.0, y0], [100.0, y0], [100.0, y1], [0.0, y1]])


def test_a_crack_between_lanes_is_closed_and_the_edges_stay():
    # two 3.5 m lanes with a 0.3 m crack between them (a buffered-centreline map)
    cracked = SceneMap(drivable_areas=[lane(0.0, 3.5), lane(3.8, 7.3)])
    region = drivable_region(cracked)
    assert isinstance(region, shapely.Polygon) and not region.interiors
    assert np.isclose(region.area, 100.0 * 7.3, rtol=1e-9)  # the crack filled, nothing more
    np.testing.assert_allclose(region.bounds, (0.0, 0.0, 100.0, 7.3), atol=1e-9)
    # the boundary has no segment inside the road any more: only the outline's four sides
    seg = boundary_segments(cracked)
    assert np.isclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1).sum(), 2 * (100 + 7.3))
    # a car straddling the crack is on the road
    area = drivable_area(cracked)
    on_crack = np.array([[50.0, 3.65, 10.0, 0.0]])
    assert not off_road_flags(on_crack, np.array([4.5, 1.9]), area).any()


def test_a_gap_a_car_fits_through_is_kept():
    wide = SceneMap(drivable_areas=[lane(0.0, 3.5), lane(3.5 + 2 * GAP_M, 7.0 + 2 * GAP_M)])
    region = drivable_region(wide)
    assert len(shapely.get_parts(region)) == 2
    assert np.isclose(region.area, 2 * 100.0 * 3.5, rtol=1e-9)
    assert drivable_region(None) is None and drivable_region(SceneMap()) is None
