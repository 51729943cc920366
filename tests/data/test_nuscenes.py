"""nuScenes source on a tiny database in the published table format (no devkit needed)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from racbf.data import load_scenes
from racbf.data.sources.nuscenes import EGO_REAR_AXLE_TO_CENTER_M
from racbf.errors import RacbfError
from tests.data.nuscenes_tables import EGO, VERSION, write_nuscenes

pytest.importorskip("shapely")  # the map-expansion reader


@pytest.fixture(scope="module")
def database(tmp_path_factory):
    return write_nuscenes(tmp_path_factory.mktemp("nuscenes"))


@pytest.fixture(scope="module")
def boston(database):
    (scene,) = load_scenes("nuscenes", str(database))
    return scene


def agent(scene, name):
    k = scene.agent_ids.index(name)
    return scene.states[k], scene.inputs[k], scene.valid[k]


def test_subset_and_grid(database, boston):
    assert boston.scene_id == "scene-0001"
    assert boston.dt == pytest.approx(0.1)
    assert boston.num_steps == 96  # 19 keyframe intervals of 0.5 s at 10 Hz, both ends
    assert set(boston.agent_ids) == {"car-acc", "car-parked", "ped", "car-gap", "ego"}  # no cone
    both = load_scenes("nuscenes", str(database), subset="all")
    assert [s.scene_id for s in both] == ["scene-0001", "scene-0002"]
    with pytest.raises(RacbfError, match="no scenes in subset 'mars'"):
        load_scenes("nuscenes", str(database), subset="mars")


def test_fitted_motion_matches_the_known_trajectories(boston):
    states, inputs, valid = agent(boston, "car-acc")
    t = boston.timestamps
    inner = valid & (t > 1.0) & (t < t[-1] - 1.0)
    assert np.abs(states[inner, 2] - (5.0 + t[inner])).max() < 0.1
    assert np.abs(inputs[inner, 0] - 1.0).max() < 0.1
    assert np.abs(states[valid, 3] - 1.0).max() < 1e-6
    states, _, valid = agent(boston, "ped")
    assert np.allclose(states[valid, 2], 1.4, atol=0.02)
    assert boston.agent_types[boston.agent_ids.index("ped")] == "pedestrian"


def test_ego_from_lidar_poses_with_box_centre_offset(boston):
    states, inputs, valid = agent(boston, "ego")
    assert valid.all()
    th = EGO["theta0"] + EGO["w"] * boston.timestamps
    rear_x = EGO["x0"] + EGO["v"] / EGO["w"] * (np.sin(th) - math.sin(EGO["theta0"]))
    centre_x = rear_x + EGO_REAR_AXLE_TO_CENTER_M * np.cos(th)
    assert np.abs(states[:, 0] - centre_x).max() < 0.05
    assert np.abs(states[10:-10, 2] - math.hypot(8.0, 0.1 * EGO_REAR_AXLE_TO_CENTER_M)).max() < 0.02
    assert np.abs(inputs[:, 1] - 0.1).max() < 0.01
    k = boston.agent_ids.index("ego")
    assert tuple(boston.extents[k]) == pytest.approx((4.084, 1.730))


def test_parked_car_is_still_and_gap_splits_the_track(boston):
    states, _, valid = agent(boston, "car-parked")
    assert np.abs(states[valid, 2]).max() < 0.5
    assert np.median(np.abs(states[valid, 2])) < 0.15
    k = boston.agent_ids.index("car-parked")
    assert tuple(boston.extents[k]) == pytest.approx((4.6, 1.9))  # from (w, l, h) sizes
    states, _, valid = agent(boston, "car-gap")
    t = boston.timestamps
    assert not valid[(t > 3.55) & (t < 4.95)].any() and valid[(t < 3.45) | (t > 5.05)].all()
    assert np.allclose(states[valid, 2], 6.0, atol=0.05)


def test_map_expansion_is_read(database, boston):
    m = boston.map
    assert m is not None and len(m.drivable_areas) == 1 and len(m.crossings) == 1
    lanes = {lane.lane_id: lane for lane in m.lanes}
    assert set(lanes) == {"lane-1", "lc-turn"}  # lane-far is outside the scene's patch
    lane = lanes["lane-1"]
    assert np.allclose(lane.centerline[:, 1], 1600.0) and lane.centerline[:, 0].max() > 750
    (scene,) = load_scenes("nuscenes", str(write_nuscenes(database.parent / "nomap", False)))
    assert scene.map is None


def corrupt(database, tmp_path, table, edit):
    import shutil

    root = tmp_path / "db"
    shutil.copytree(database, root)
    file = root / VERSION / f"{table}.json"
    records = json.loads(file.read_text())
    text = edit(records)
    file.write_bytes(text if isinstance(text, bytes) else json.dumps(records).encode())
    return root, file


@pytest.mark.parametrize(
    ("table", "edit", "message"),
    [
        (
            "sample_annotation",
            lambda r: r[3].update(translation=[1.0, float("nan"), 0.0]),
            r"row 4, field 'translation': not finite",
        ),
        (
            "sample_annotation",
            lambda r: r[0].update(size=[-1.0, 4.0, 1.5]),
            r"row 1, field 'size': must be positive",
        ),
        (
            "sample_annotation",
            lambda r: r[2].update(translation=["a", 1.0, 0.0]),
            r"row 3, field 'translation': expected 3 number",
        ),
        ("sample_annotation", lambda r: r.append(dict(r[0], token="dup")), "duplicate frame"),
        ("ego_pose", lambda r: r[5].pop("rotation"), r"row 6, field 'rotation'"),
        ("sample", lambda r: r[3].update(timestamp=r[2]["timestamp"] - 1), "time goes backwards"),
        (  # the last sample 1e5 s after the first: a million 0.1 s steps, refused unallocated
            "sample",
            lambda r: [x.update(timestamp=x["timestamp"] + 10**11) for x in r if not x["next"]],
            r"a scene has at most 100000",
        ),
        ("scene", lambda r: b"\x00\x01binary\xff", "not valid JSON"),
        ("scene", lambda r: b"", "not valid JSON"),
        (
            "instance",
            lambda r: b'{"a": 1}',
            "not a list of records",
        ),
        ("log", lambda r: r[0].pop("location"), "inconsistent nuScenes tables"),
    ],
)
def test_bad_tables_name_the_file(database, tmp_path, table, edit, message):
    root, file = corrupt(database, tmp_path, table, edit)
    with pytest.raises(RacbfError, match=message) as err:
        load_scenes("nuscenes", str(root))
    assert "\n" not in str(err.value)
    if "inconsistent" not in message and "backwards" not in message:
        assert str(file) in str(err.value)


def test_missing_table_and_version(database, tmp_path):
    root, file = corrupt(database, tmp_path, "attribute", lambda r: None)
    file.unlink()
    with pytest.raises(RacbfError, match="attribute.json: missing nuScenes table"):
        load_scenes("nuscenes", str(root))
    with pytest.raises(RacbfError, match="no such nuScenes version"):
        load_scenes("nuscenes", str(root), version="v1.0-trainval")
