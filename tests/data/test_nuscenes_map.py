"""The map-expansion reader: lane centrelines against closed-form geometry, patch queries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racbf.data import load_scenes
from racbf.data.sources.nuscenes_arcline import check_arcline, discretize_lane
from tests.data.nuscenes_tables import TURN, turn_point, write_nuscenes

pytest.importorskip("shapely")

from racbf.data.sources.nuscenes_map import NuScenesMapExpansion


@pytest.fixture(scope="module")
def database(tmp_path_factory):
    return write_nuscenes(tmp_path_factory.mktemp("nuscenes"))


@pytest.fixture(scope="module")
def expansion(database):
    return NuScenesMapExpansion(database / "maps" / "expansion" / "boston-seaport.json")


def test_turn_centreline_follows_the_closed_form(database):
    (scene,) = load_scenes("nuscenes", str(database))
    (lane,) = [lane for lane in scene.map.lanes if lane.lane_id == "lc-turn"]
    length = math.pi * TURN["radius"] + TURN["straight"]
    n = math.ceil(length / 0.5) + 1
    expected = np.array([turn_point(s) for s in np.linspace(0.0, length, n)])
    assert lane.centerline.shape == (n, 2)
    assert np.abs(lane.centerline - expected).max() < 1e-9
    assert np.linalg.norm(np.diff(lane.centerline, axis=0), axis=1).max() <= 0.5
    assert lane.centerline[-1] == pytest.approx((780.0, 1640.0), abs=1e-9)


def test_headings_and_joined_paths():
    """Two paths: their poses one after the other, both ends kept; the heading is the tangent."""
    right = {"start_pose": [0.0, 0.0, math.pi / 2], "shape": "RSR", "radius": 5.0}
    right["segment_length"] = [math.pi * 5.0, 0.0, 0.0]  # a half circle about (5, 0)
    line = {"start_pose": [10.0, 0.0, -math.pi / 2], "shape": "LSL", "radius": 1.0}
    line["segment_length"] = [0.0, 3.0, 0.0]
    assert check_arcline(right) is None and check_arcline(line) is None
    poses = discretize_lane([right, line], 0.5)
    arc, straight = poses[:33], poses[33:]  # ceil(5π / 0.5) + 1 = 33, then 3 / 0.5 + 1 = 7
    assert len(straight) == 7
    angle = np.pi - np.linspace(0.0, np.pi, 33)  # position angle about the centre (5, 0)
    assert (
        np.abs(arc[:, :2] - np.stack([5 + 5 * np.cos(angle), 5 * np.sin(angle)], -1)).max() < 1e-9
    )
    heading = np.angle(np.exp(1j * (angle - np.pi / 2)))
    assert np.abs(np.angle(np.exp(1j * (arc[:, 2] - heading)))).max() < 1e-9
    assert np.allclose(straight[:, :2], np.stack([np.full(7, 10.0), -np.arange(7) * 0.5], -1))
    assert discretize_lane([dict(line, segment_length=[0.0, 0.0, 0.0])], 0.5).shape == (2, 3)


def test_records_in_patch_and_rings(expansion):
    found = expansion.records_in_patch((700.0, 1550.0, 765.0, 1650.0))
    assert found == {
        "drivable_area": ["da-1"],
        "ped_crossing": ["pc-1"],
        "lane": ["lane-1"],
        "lane_connector": ["lc-turn"],
    }
    empty = expansion.records_in_patch((3000.0, 3000.0, 3001.0, 3001.0))
    assert all(tokens == [] for tokens in empty.values())
    ring = expansion.ring("p-cross")
    assert ring.tolist() == [[700, 1590], [706, 1590], [706, 1610], [700, 1610], [700, 1590]]


def test_same_poses_as_the_devkit_where_it_is_installed():
    """An independent implementation of the format, where one is present (not a dependency)."""
    devkit = pytest.importorskip("nuscenes.map_expansion.arcline_path_utils")
    rng = np.random.default_rng(3)
    for _ in range(200):
        lane = [
            {
                "start_pose": [float(v) for v in rng.uniform(-500, 500, 3)],
                "shape": str(rng.choice(["LSL", "LSR", "RSL", "RSR", "LRL", "RLR"])),
                "radius": float(rng.uniform(1, 100)),
                "segment_length": [float(v) for v in rng.uniform(0, 20, 3) * (rng.random(3) > 0.2)],
            }
            for _ in range(int(rng.integers(1, 4)))
        ]
        theirs = np.array(devkit.discretize_lane(lane, 0.5))
        ours = discretize_lane(lane, 0.5)
        assert theirs.shape == ours.shape
        assert np.abs(theirs[:, :2] - ours[:, :2]).max() < 1e-9
