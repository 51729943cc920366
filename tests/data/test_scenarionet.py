"""ScenarioNet source: the shared nuScenes / Waymo pickles against their raw values, synthetic
files with known truth, and ScenarioNet's dataset_summary / dataset_mapping layout.

The adapter is called directly (one Scene per file); :func:`load_scenes` may further cut long
recordings into windows, which is the registry's business, checked once at the end."""

from __future__ import annotations

import pickle
import sys
import time
import types
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import shapely

from racbf.data import load_scenes
from racbf.data.fitting import segments
from racbf.data.safe_pickle import load_pickle
from racbf.data.sources.scenarionet import load_scenarionet_scenes
from racbf.errors import RacbfError

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "scenarionet"
NUSCENES = ["0061", "0103", "0553", "0757", "0796", "1077", "1100"]
WAYMO = [
    "250011f460de6135",
    "2831b6fde0420b0d",
    "4d320edc9cb801a3",
    "53e9adfdac0eb822",
    "6f85f27e0243fc10",
    "7b24d74b506c94ce",
    "8799c31b5be1f312",
    "8a346109094cd5aa",
    "8d3d061e518531d0",
    "903f0fd7bf4a17cb",
    "b36a6d0bc9e525bc",
    "c403d5992cab9e0",
    "eb4b91b10ca94ff2",
]
FILES = [f"nuscenes/sd_nuscenes_scene-{n}.pkl" for n in NUSCENES] + [
    f"waymo/sd_waymo_{n}.pkl" for n in WAYMO
]
OLD_FORMAT = [
    "waymo/sd_waymo_8799c31b5be1f312.pkl",
    "waymo/sd_waymo_2831b6fde0420b0d.pkl",
    "waymo/sd_waymo_8d3d061e518531d0.pkl",
]
INTERPOLATING_FIT = {"degree": 4, "window_s": 0.01, "fold_yaw_flips": False}
DYNAMIC = {"VEHICLE": "vehicle", "PEDESTRIAN": "pedestrian", "CYCLIST": "cyclist"}


# ---------------------------------------------------------------- raw values, read in the test


def column(state: dict, name: str, width: int) -> np.ndarray:
    """A raw state field as float64 ``[T, width]`` (the files mix (T,), (T, 1) and (T, C))."""
    values = np.asarray(state[name], dtype=np.float64)
    return values.reshape(len(values), -1)[:, :width]


def raw_track(track: dict) -> dict[str, np.ndarray]:
    state = track["state"]
    if "size" in state:
        size = column(state, "size", 2)
    else:
        size = np.hstack([column(state, "length", 1), column(state, "width", 1)])
    return {
        "valid": column(state, "valid", 1)[:, 0] != 0,
        "xy": column(state, "position", 2),
        "heading": column(state, "heading", 1)[:, 0],
        "velocity": column(state, "velocity", 2),
        "size": size,
    }


@pytest.fixture(scope="module")
def shared():
    if not SHARED.is_dir():
        pytest.skip(f"shared ScenarioNet data not found at {SHARED}")
    return SHARED


@pytest.fixture(scope="module")
def corpus(shared):
    """name -> (scene with the default fit, scene with an interpolating fit, raw dict, load s)."""
    out = {}
    for name in FILES:
        start = time.process_time()
        (scene,) = load_scenarionet_scenes(str(shared / name))
        seconds = time.process_time() - start  # CPU s: robust to a busy machine
        (exact,) = load_scenarionet_scenes(str(shared / name), fit=INTERPOLATING_FIT)
        raw = load_pickle(shared / name)
        raw["tracks"] = {str(k): v for k, v in raw["tracks"].items()}
        out[name] = (scene, exact, raw, seconds)
    return out


def wrapped(angle: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * angle))


# ---------------------------------------------------------------- the shared files


@pytest.mark.parametrize("name", FILES)
def test_scene_header_and_ego(corpus, name):
    scene, _, raw, seconds = corpus[name]
    metadata = raw.get("metadata") or {}
    assert (
        scene.scene_id == metadata.get("scenario_id", raw["id"]) == Path(name).stem.split("_")[-1]
    )
    ts = np.asarray(metadata.get("ts", raw.get("ts")), dtype=np.float64)
    assert scene.num_steps == len(ts) and scene.dt == pytest.approx(0.1, abs=5e-4)
    sdc = str(metadata["sdc_id"] if "sdc_id" in metadata else raw["sdc_track_index"])
    assert scene.ego_id == sdc and scene.agent_types[scene.agent_ids.index(sdc)] == "vehicle"
    assert seconds < 2.0  # the largest (227 Waymo tracks, 480 lanes) takes ~0.2 s here


@pytest.mark.parametrize("name", FILES)
def test_agents_types_and_extents(corpus, name):
    scene, _, raw, _ = corpus[name]
    expected = {}
    for tid, track in raw["tracks"].items():
        values = raw_track(track)
        if track["type"] in DYNAMIC and values["valid"].any():
            size = np.median(values["size"][values["valid"]], axis=0)
            if track["type"] != "PEDESTRIAN":
                size = np.sort(size)[::-1]  # a vehicle's length is its long side
            expected[tid] = (DYNAMIC[track["type"]], size)
    assert sorted(scene.agent_ids) == sorted(expected)  # static objects and never-valid dropped
    for k, tid in enumerate(scene.agent_ids):
        assert scene.agent_types[k] == expected[tid][0]
        assert np.allclose(scene.extents[k], expected[tid][1], atol=1e-6)
    if "nuscenes" in name:  # the Renault Zoe, stored by ScenarioNet as 1.73 long x 4.08 wide
        assert np.allclose(scene.extents[scene.agent_ids.index("ego")], [4.08, 1.73], atol=0.01)


def test_corpus_counts_match_the_readme(corpus):
    counts = Counter(t for scene, _, _, _ in corpus.values() for t in scene.agent_types)
    never_valid = Counter(
        track["type"]
        for _, _, raw, _ in corpus.values()
        for track in raw["tracks"].values()
        if not raw_track(track)["valid"].any()
    )
    # README-real.md: nuScenes 252 vehicles, 142 pedestrians, 20 cyclists; Waymo 1,157, 58, 15
    assert counts["vehicle"] == 252 + 1157 - never_valid["VEHICLE"]
    assert counts["pedestrian"] == 142 + 58 - never_valid["PEDESTRIAN"]
    assert counts["cyclist"] == 20 + 15 - never_valid["CYCLIST"]
    assert counts["other"] == 0


@pytest.mark.parametrize("name", FILES)
def test_states_are_the_recorded_values_on_the_grid(corpus, name):
    """With an interpolating fit, masks are the file's ``valid`` and each valid sample is moved
    from its stamp to its grid time ``ts[0] + k·dt``: linear in time between the track's
    neighbouring samples (``np.interp``, checked where both neighbours are valid; Waymo's stamps
    are up to ~10 ms off the grid, which moves a fast car by up to 0.2 m); invalid steps are
    zero."""
    _, exact, raw, _ = corpus[name]
    metadata = raw.get("metadata") or {}
    ts = np.asarray(metadata.get("ts", raw.get("ts")), dtype=np.float64)
    grid = ts[0] + np.arange(exact.num_steps) * exact.dt
    assert exact.num_steps == len(ts) and abs(grid[-1] - ts[-1]) < 0.011 * exact.dt
    for k, tid in enumerate(exact.agent_ids):
        values = raw_track(raw["tracks"][tid])
        valid = values["valid"]
        xy = box_centres(name, tid == exact.ego_id, values)
        assert np.array_equal(exact.valid[k], valid)
        inner = valid & np.r_[False, valid[:-2] & valid[2:], False]
        for c in (0, 1):
            line = np.interp(grid[inner], ts[valid], xy[valid, c])
            assert np.abs(exact.states[k, inner, c] - line).max(initial=0.0) < 1e-5
        turn = np.interp(grid[inner], ts[valid], np.unwrap(values["heading"][valid]))
        assert np.abs(wrapped(exact.states[k, inner, 3] - turn)).max(initial=0.0) < 1e-6
        assert not exact.states[k, ~valid].any()


def box_centres(name: str, ego: bool, values: dict) -> np.ndarray:
    """A track's recorded box centres ``[T, 2]``: ScenarioNet's nuScenes ego is recorded at its
    rear axle (the converter stores nuScenes' ``ego_pose``), 1.3 m behind its centre."""
    if not ("nuscenes" in name and ego):
        return values["xy"]
    heading = values["heading"]
    return values["xy"] + 1.3 * np.stack([np.cos(heading), np.sin(heading)], -1)


def interior(valid: np.ndarray, margin: int) -> np.ndarray:
    """``valid [A, T]`` without ``margin`` samples at each end of each valid run."""
    out = np.zeros_like(valid)
    for a, start, length in zip(*segments(valid), strict=True):
        if length > 2 * margin:
            out[a, start + margin : start + length - margin] = True
    return out


@pytest.mark.parametrize("name", FILES)
def test_fitted_states_follow_the_recording(corpus, name):
    """The default Bézier fit stays near the raw positions, headings and recorded speeds."""
    scene, _, raw, _ = corpus[name]
    tracks = [raw_track(raw["tracks"][tid]) for tid in scene.agent_ids]
    xy = np.stack(
        [box_centres(name, tid == scene.ego_id, t) for tid, t in zip(scene.agent_ids, tracks)]
    )
    heading = np.stack([t["heading"] for t in tracks])
    velocity = np.stack([t["velocity"] for t in tracks])
    speed = np.hypot(velocity[..., 0], velocity[..., 1])
    valid = scene.valid
    error = np.linalg.norm(scene.states[..., :2] - xy, axis=-1)[valid]
    assert np.percentile(error, 95) < 0.3
    moving = valid & (speed > 3.0)
    turn = np.degrees(np.abs(wrapped(scene.states[..., 3] - heading)))[moving]
    assert np.percentile(turn, 95) < 3.0
    # speeds away from the ends of a track (where a window-2 s fit has half a window)
    forward = np.cos(scene.states[..., 3] - np.arctan2(velocity[..., 1], velocity[..., 0])) > 0
    inner = interior(valid, 10) & forward
    miss = np.abs(scene.states[..., 2] - speed)[inner]
    assert np.median(miss) < 0.5 and np.percentile(miss, 90) < 1.0


def lane_agreement(scene) -> tuple[float, float, float]:
    """Over vehicle samples moving > 3 m/s: the share within 1.5 m of a lane centreline, and of
    those, the share where such a lane runs within 30° of the heading, and of the reversed
    heading."""
    segs, dirs = [], []
    for lane in scene.map.lanes:
        c = lane.centerline
        segs.append(np.stack([c[:-1], c[1:]], axis=1))
        step = np.diff(c, axis=0)
        dirs.append(np.arctan2(step[:, 1], step[:, 0]))
    tree = shapely.STRtree(shapely.linestrings(np.concatenate(segs)))
    dirs = np.concatenate(dirs)
    vehicles = np.array(scene.agent_types) == "vehicle"
    moving = scene.valid & vehicles[:, None] & (scene.states[..., 2] > 3.0)
    samples = scene.states[moving][::3]
    point, seg = tree.query(shapely.points(samples[:, :2]), predicate="dwithin", distance=1.5)
    near = np.zeros(len(samples), dtype=bool)
    near[point] = True
    shares = []
    for flip in (0.0, np.pi):
        agree = np.zeros(len(samples), dtype=bool)
        ok = np.cos(samples[point, 3] + flip - dirs[seg]) > np.cos(np.radians(30.0))
        np.logical_or.at(agree, point, ok)
        shares.append(float(agree[near].mean()))
    return float(near.mean()), *shares


@pytest.mark.parametrize("name", FILES)
def test_lanes_run_in_the_direction_of_traffic(corpus, name):
    scene, _, _, _ = corpus[name]
    near, agree, reversed_agree = lane_agreement(scene)
    assert near > 0.7 and agree > 0.85
    assert reversed_agree < 0.2  # the check tells a reversed centreline apart


@pytest.mark.parametrize("name", FILES)
def test_drivable_area_and_crossings(corpus, name):
    scene, _, raw, _ = corpus[name]
    areas = shapely.STRtree([shapely.Polygon(p) for p in scene.map.drivable_areas])
    vehicles = np.array(scene.agent_types) == "vehicle"
    moving = scene.valid & vehicles[:, None] & (scene.states[..., 2] > 3.0)
    points = shapely.points(scene.states[moving][::3, :2])
    inside, _ = areas.query(points, predicate="within")
    assert len(np.unique(inside)) > 0.75 * len(points)
    crosswalks = [
        f
        for f in raw["map_features"].values()
        if isinstance(f.get("type"), str) and f["type"] in ("CROSSWALK", "CROSS_WALK")
    ]
    assert len(scene.map.crossings) == len(crosswalks)
    lanes = [
        f
        for f in raw["map_features"].values()
        if isinstance(f.get("type"), str)
        and (f["type"].startswith("LANE_") or f["type"] == "UNKNOWN")
        and len(f["polyline"]) >= 2
    ]
    assert len(scene.map.lanes) == len(lanes)
    assert all(lane.centerline.dtype == np.float64 for lane in scene.map.lanes)


@pytest.mark.parametrize("name", OLD_FORMAT)
def test_old_formats(corpus, name):
    scene, _, raw, _ = corpus[name]
    assert "metadata" not in raw and isinstance(raw["ts"], list)
    assert scene.ego_id == str(raw["sdc_track_index"]) and scene.num_steps == len(raw["ts"])
    assert all(isinstance(a, str) for a in scene.agent_ids)


def test_eb4b_defaultdict_is_read_as_a_plain_dict(shared):
    raw = load_pickle(shared / "waymo" / "sd_waymo_eb4b91b10ca94ff2.pkl")
    assert type(raw["metadata"]["number_summary"]) is dict


# ---------------------------------------------------------------- synthetic files


def scene_dict(num_steps: int = 60, old: bool = False, ts: np.ndarray | None = None) -> dict:
    """A scene in ScenarioNet's layout with known motion: car (5 m/s at 0.3 rad, valid from
    step 10), ego (8 m/s at 0.1 rad), a slow pedestrian, a cone; a lane along +x, a crosswalk.
    ``old``: the older MetaDrive layout (top-level ts / sdc_track_index, int ids, (T, 1) and
    ``size`` fields). ``ts``: the time stamps, s (default: ``num_steps`` of 0.1 s)."""
    t = np.arange(num_steps) * 0.1 if ts is None else np.asarray(ts, dtype=np.float64)
    num_steps = len(t)

    def track(kind, start, speed, yaw, first_valid, length, width):
        direction = np.array([np.cos(yaw), np.sin(yaw)])
        valid = np.arange(num_steps) >= first_valid
        position = np.zeros((num_steps, 3))
        position[:, :2] = np.asarray(start) + speed * t[:, None] * direction
        velocity = np.broadcast_to(speed * direction, (num_steps, 2)).copy()
        state = {"position": position, "heading": np.full(num_steps, yaw), "velocity": velocity}
        state = {
            k: np.where(valid.reshape(-1, *[1] * (v.ndim - 1)), v, 0.0) for k, v in state.items()
        }
        box = np.where(valid[:, None], [length, width, 1.5], 0.0)
        if old:
            state["heading"] = state["heading"][:, None]
            state |= {"valid": valid[:, None].astype(np.float64), "size": box}
        else:
            state |= {"valid": valid, "length": box[:, 0], "width": box[:, 1], "height": box[:, 2]}
        return {"type": kind, "state": state, "metadata": {"type": kind}}

    tracks = {
        "car": track("VEHICLE", (0.0, -10.0), 5.0, 0.3, 10, 4.5, 1.9),
        "ego": track("VEHICLE", (-20.0, 0.0), 8.0, 0.1, 0, 1.8, 4.6),
        "ped": track("PEDESTRIAN", (5.0, 5.0), 1.2, 1.5, 0, 0.6, 0.7),
        "cone": track("TRAFFIC_CONE", (3.0, 3.0), 0.0, 0.0, 0, 0.4, 0.4),
    }
    x = np.linspace(-40.0, 80.0, 121)
    lane = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    features = {
        "lane-1": {
            "type": "LANE_SURFACE_STREET",
            "polyline": lane,
            "width": np.full((121, 2), 1.8),
        },
        "stub": {"type": "LANE_SURFACE_STREET", "polyline": lane[:1]},
        "line": {"type": "ROAD_LINE_SOLID_SINGLE_WHITE", "polyline": lane + [0, 1.8, 0]},
        "walk": {
            "type": "CROSSWALK",
            "polygon": np.array([[10, -5, 0], [12, -5, 0], [12, 5, 0], [10, 5, 0.0]]),
        },
        "odd": {"type": {"polygon": []}},
    }
    scene = {
        "id": "synthetic-1",
        "tracks": tracks,
        "map_features": features,
        "dynamic_map_states": {},
    }
    if old:
        scene["tracks"] = {k: v for k, v in zip((7, 3, 9, 1), tracks.values(), strict=True)}
        return scene | {"version": "old format", "ts": list(t), "sdc_track_index": "3"}
    metadata = {"scenario_id": "synthetic-1", "ts": t, "sdc_id": "ego", "dataset": "test"}
    return scene | {"version": "v1.2", "length": num_steps, "metadata": metadata}


def write_pickle(path: Path, payload, protocol: int = pickle.HIGHEST_PROTOCOL) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(payload, protocol=protocol))
    return path


@pytest.mark.parametrize("old", [False, True])
def test_synthetic_scene_known_truth(tmp_path, old):
    (scene,) = load_scenarionet_scenes(str(write_pickle(tmp_path / "s.pkl", scene_dict(old=old))))
    ids = ["7", "3", "9"] if old else ["car", "ego", "ped"]
    assert scene.agent_ids == ids and scene.agent_types == ["vehicle", "vehicle", "pedestrian"]
    assert scene.ego_id == ids[1] and scene.scene_id == "synthetic-1" and scene.dt == 0.1
    car = scene.agent_ids.index(ids[0])
    assert not scene.valid[car, :10].any() and scene.valid[car, 10:].all()
    t = scene.timestamps[10:]
    truth = np.column_stack([5.0 * t * np.cos(0.3), -10.0 + 5.0 * t * np.sin(0.3)])
    assert np.abs(scene.states[car, 10:, :2] - truth).max() < 1e-6
    assert np.allclose(scene.states[car, 10:, 2], 5.0, atol=1e-6)
    assert np.allclose(scene.states[car, 10:, 3], 0.3, atol=1e-9)
    assert np.allclose(scene.extents, [[4.5, 1.9], [4.6, 1.8], [0.6, 0.7]])
    lanes = scene.map.lanes
    assert [lane.lane_id for lane in lanes] == ["lane-1"]  # the one-point stub is skipped
    assert lanes[0].centerline.shape == (121, 2) and lanes[0].centerline[0, 0] == -40.0
    (area,) = scene.map.drivable_areas  # buffered by the lane's 1.8 m half-width
    assert shapely.Polygon(area).area == pytest.approx(120 * 3.6 + np.pi * 1.8**2, rel=0.03)
    (walk,) = scene.map.crossings
    assert walk.shape == (4, 2)


def test_lane_half_width_option_and_nuscenes_polygons(tmp_path):
    raw = scene_dict()
    del raw["map_features"]["lane-1"]["width"]
    file = write_pickle(tmp_path / "s.pkl", raw)
    (scene,) = load_scenarionet_scenes(str(file), lane_half_width=1.0)
    assert shapely.Polygon(scene.map.drivable_areas[0]).area == pytest.approx(240 + np.pi, rel=0.03)
    square = [[0, -2], [10, -2], [10, 2], [0, 2]]
    raw["map_features"]["lane-1"]["polygon"] = square
    (scene,) = load_scenarionet_scenes(str(write_pickle(file, raw)))
    assert np.array_equal(scene.map.drivable_areas[0], square)  # a lane polygon is kept as is
    with pytest.raises(RacbfError, match="lane_half_width"):
        load_scenarionet_scenes(str(file), lane_half_width="wide")


def test_description_class_is_read_as_a_dict(tmp_path, monkeypatch):
    """A pickled ``metadrive...ScenarioDescription`` (a dict subclass) loads as a plain dict."""
    name = "metadrive.scenario.scenario_description"
    module = types.ModuleType(name)
    module.ScenarioDescription = type("ScenarioDescription", (dict,), {"__module__": name})
    for parent in ("metadrive", "metadrive.scenario"):
        monkeypatch.setitem(sys.modules, parent, types.ModuleType(parent))
    monkeypatch.setitem(sys.modules, name, module)
    file = write_pickle(tmp_path / "sd.pkl", module.ScenarioDescription(scene_dict()))
    assert name.encode() in file.read_bytes()  # the pickle names the class
    (scene,) = load_scenarionet_scenes(str(file))
    assert scene.scene_id == "synthetic-1" and scene.ego_id == "ego"


def test_summary_and_mapping_layout(shared, tmp_path):
    """The summary lists the scenes; the mapping places them; other pickles are ignored."""
    names = ["sd_nuscenes_scene-0757.pkl", "sd_waymo_8799c31b5be1f312.pkl"]
    (tmp_path / "part_b").mkdir()
    (tmp_path / "part_a").mkdir()
    (tmp_path / "part_b" / names[0]).symlink_to(shared / "nuscenes" / names[0])
    (tmp_path / "part_a" / names[1]).symlink_to(shared / "waymo" / names[1])
    write_pickle(tmp_path / "part_a" / "not_listed.pkl", [1, 2, 3])  # would fail if read
    write_pickle(tmp_path / "dataset_summary.pkl", {n: {"length": 1} for n in names})
    write_pickle(tmp_path / "dataset_mapping.pkl", {names[0]: "part_b", names[1]: "part_a"})
    scenes = load_scenarionet_scenes(str(tmp_path))
    assert [s.scene_id for s in scenes] == ["8799c31b5be1f312", "scene-0757"]  # sorted paths
    (tmp_path / "part_a" / "not_listed.pkl").unlink()
    for index in ("part_b/dataset_mapping.pkl", "part_b/deeper/dataset_summary.pkl"):
        (tmp_path / index).parent.mkdir(exist_ok=True)
        (tmp_path / index).write_bytes(b"")  # would fail if read: an index is never a scene
    walked = load_scenarionet_scenes(str(tmp_path / "part_b"))
    assert [s.scene_id for s in walked] == ["scene-0757"]
    (tmp_path / "part_a" / names[1]).unlink()
    with pytest.raises(RacbfError, match="lists 'sd_waymo_8799c31b5be1f312.pkl'"):
        load_scenarionet_scenes(str(tmp_path))


def test_the_registry_reaches_the_adapter(tmp_path):
    file = write_pickle(tmp_path / "s.pkl", scene_dict())
    scenes = load_scenes("scenarionet", str(file))
    assert scenes and all(s.ego_id == "ego" and "car" in s.agent_ids for s in scenes)
