"""Lane matching (racbf.data.lanes) on a hand-made two-way road and on the shared real maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from racbf.data.lanes import LaneIndex
from racbf.data.scene import Lane, SceneMap

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def two_way_road() -> SceneMap:
    """An eastbound lane along y = −1.75 and a westbound lane along y = +1.75 (x in [0, 100]),
    each a polyline with uneven point spacing."""
    xs = np.array([0.0, 3.0, 40.0, 41.0, 100.0])
    east = Lane(np.stack([xs, np.full_like(xs, -1.75)], axis=1), lane_id="east")
    west = Lane(np.stack([xs[::-1], np.full_like(xs, 1.75)], axis=1), lane_id="west")
    return SceneMap(lanes=[east, west])


def test_matches_the_lane_running_the_poses_way():
    index = LaneIndex(two_way_road())
    xy = np.array([[20.0, -1.0], [20.0, -1.0], [70.0, 1.0], [50.0, 0.0], [50.0, 9.0]])
    heading = np.array([0.05, np.pi, np.pi - 0.1, np.pi / 2, 0.0])
    m = index.locate(xy, heading)
    # east-facing car on the eastbound lane, 0.75 m left of its centreline
    assert m.found[0] and m.lane[0] == 0
    assert m.heading[0] == pytest.approx(0.0) and m.lateral[0] == pytest.approx(0.75)
    # the same spot facing west: the westbound lane, 2.75 m to the right (left is +y for east,
    # −y for west: the pose is at y = −1 and the west lane's left is −y)
    assert m.found[1] and m.lane[1] == 1
    assert m.heading[1] == pytest.approx(np.pi) and m.lateral[1] == pytest.approx(2.75)
    assert m.found[2] and m.lane[2] == 1 and m.lateral[2] == pytest.approx(0.75)
    # crossing the road at right angles, and 7 m off the road: no lane
    assert not m.found[3] and m.lane[3] == -1 and m.heading[3] == pytest.approx(np.pi / 2)
    assert not m.found[4] and m.lateral[4] == 0.0


def test_no_lanes_finds_nothing():
    for scene_map in (None, SceneMap()):
        m = LaneIndex(scene_map).locate(np.zeros((3, 2)), np.zeros(3))
        assert not m.found.any() and (m.lane == -1).all()


def _moving_vehicle_poses(scene):
    veh = np.asarray(scene.agent_types) == "vehicle"
    moving = scene.valid & (scene.states[..., 2] > 3.0) & veh[:, None]
    return scene.states[..., :2][moving], scene.states[..., 3][moving]


@pytest.mark.parametrize(
    ("source", "sub"),
    [
        ("scenarionet", "scenarionet/nuscenes/sd_nuscenes_scene-0061.pkl"),
        ("scenarionet", "scenarionet/waymo"),
        ("commonroad", "commonroad/USA_US101/USA_US101-10_1_T-1.xml"),
        ("av2", "av2/sensor"),
    ],
)
def test_real_traffic_drives_along_its_lanes(source, sub):
    """Lanes are loaded in their direction of travel: most moving vehicles of real recordings
    find a lane running their way near them (reversed centrelines would find almost none)."""
    path = SHARED / sub
    if not path.exists():
        pytest.skip(f"shared data not present: {path}")
    from racbf.data import load_scenes

    scenes = load_scenes(source, path)
    found, total = 0, 0
    for scene in scenes[:3]:
        xy, heading = _moving_vehicle_poses(scene)
        m = LaneIndex(scene.map).locate(xy, heading)
        found, total = found + int(m.found.sum()), total + len(heading)
        # reversed lanes: the same poses turned around should mostly find nothing
        back = LaneIndex(scene.map).locate(xy, heading + np.pi)
        assert back.found.mean() < m.found.mean()
    assert total > 100
    assert found / total >= 0.6
