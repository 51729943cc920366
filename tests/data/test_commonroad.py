"""CommonRoad source: hand-built scenarios with known truth, resampling, the ego rule, and the
real shared scenarios checked against their XML read independently with ElementTree.

:func:`scenario_xml` writes a minimal 2020a scenario; the bad-input tests
(``tests/reliability/test_commonroad_input.py``) edit its output.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest
import shapely

from racbf.data import load_scenes
from racbf.data.scene import SceneMap
from racbf.data.sources.commonroad import Tracks, ego_candidates, pick_ego, resample
from racbf.errors import RacbfError

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "commonroad"
needs_reader = pytest.mark.skipif(
    find_spec("commonroad") is None, reason="commonroad-io is not installed (extra [commonroad])"
)
EXACT_FIT = {"degree": 4, "window_s": 0.01}  # 5-sample windows, degree 4: fits interpolate
XML_TYPES = {
    "car": "vehicle",
    "truck": "vehicle",
    "bus": "vehicle",
    "taxi": "vehicle",
    "pedestrian": "pedestrian",
    "bicycle": "cyclist",
    "motorcycle": "cyclist",
}


# --------------------------------------------------------------------------- hand-built files


def _point(x: float, y: float) -> str:
    return f"<point><x>{x!r}</x><y>{y!r}</y></point>"


def _state(tag: str, step: int, x: float, y: float, theta: float, v: float) -> str:
    return (
        f"<{tag}><position>{_point(x, y)}</position>"
        f"<orientation><exact>{theta!r}</exact></orientation>"
        f"<time><exact>{step}</exact></time><velocity><exact>{v!r}</exact></velocity>"
        f"<acceleration><exact>0.0</exact></acceleration></{tag}>"
    )


def obstacle(oid, kind, states, shape=("rectangle", 4.5, 1.8), tag="dynamicObstacle") -> dict:
    """An obstacle for :func:`scenario_xml`; ``states`` rows are (step, x, y, θ, v)."""
    return {"id": oid, "type": kind, "states": states, "shape": shape, "tag": tag}


def straight(oid, kind="car", steps=range(20), x0=0.0, y=0.0, speed=10.0, dt=0.1, **kw) -> dict:
    """An obstacle driving along +x at ``speed`` m/s."""
    rows = [(k, x0 + speed * dt * k, y, 0.0, speed) for k in steps]
    return obstacle(oid, kind, rows, **kw)


def lanelet(lid, left, right, successors=(), predecessors=(), types=("highway",)) -> dict:
    return {
        "id": lid,
        "left": left,
        "right": right,
        "successors": successors,
        "predecessors": predecessors,
        "types": types,
    }


ROAD = [
    lanelet(1, [(0, 2), (50, 2)], [(0, -2), (50, -2)], successors=[2]),
    lanelet(2, [(50, 2), (100, 2)], [(50, -2), (100, -2)], predecessors=[1]),
]


def scenario_xml(obstacles, lanelets=ROAD, dt=0.1, benchmark_id="ZAM_Test-1_1_T-1") -> str:
    """A CommonRoad 2020a scenario file's text."""
    parts = [
        '<?xml version="1.0" encoding="utf-8"?>',
        (
            f'<commonRoad timeStepSize="{dt}" commonRoadVersion="2020a" author="racbf tests" '
            f'affiliation="racbf" source="hand-built" benchmarkID="{benchmark_id}" '
            'date="2024-01-01">'
        ),
        (
            "<location><geoNameId>-999</geoNameId><gpsLatitude>999.0</gpsLatitude>"
            "<gpsLongitude>999.0</gpsLongitude></location>"
        ),
        "<scenarioTags><highway/></scenarioTags>",
    ]
    for ll in lanelets:
        parts.append(f'<lanelet id="{ll["id"]}">')
        for bound in ("left", "right"):
            parts.append(f"<{bound}Bound>{''.join(_point(*p) for p in ll[bound])}</{bound}Bound>")
        parts += [f'<predecessor ref="{r}"/>' for r in ll["predecessors"]]
        parts += [f'<successor ref="{r}"/>' for r in ll["successors"]]
        parts += [f"<laneletType>{t}</laneletType>" for t in ll["types"]]
        parts.append("</lanelet>")
    for ob in obstacles:
        kind, *size = ob["shape"]
        shape = (
            f"<rectangle><length>{size[0]}</length><width>{size[1]}</width></rectangle>"
            if kind == "rectangle"
            else f"<circle><radius>{size[0]}</radius></circle>"
        )
        parts.append(f'<{ob["tag"]} id="{ob["id"]}"><type>{ob["type"]}</type>')
        parts.append(f"<shape>{shape}</shape>{_state('initialState', *ob['states'][0])}")
        if len(ob["states"]) > 1:
            body = "".join(_state("state", *s) for s in ob["states"][1:])
            parts.append(f"<trajectory>{body}</trajectory>")
        parts.append(f"</{ob['tag']}>")
    parts.append("</commonRoad>\n")
    return "\n".join(parts)


def write_xml(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def agent(scene, oid: str) -> int:
    return scene.agent_ids.index(oid)


@needs_reader
def test_hand_built_scenario_has_its_known_agents_map_and_ego(tmp_path):
    obstacles = [
        straight(10, "car"),
        straight(11, "truck", x0=-20.0, y=3.5, speed=8.0, shape=("rectangle", 12.0, 2.5)),
        straight(12, "motorcycle", steps=range(5, 15), y=-3.5, speed=12.0),
        obstacle(
            13,
            "pedestrian",
            [(k, 30.0, 5.0 + 0.1 * k, math.pi / 2, 1.0) for k in range(8)],
            shape=("circle", 0.35),
        ),
        obstacle(14, "train", [(k, 5.0 * k, 40.0, 0.0, 50.0) for k in range(20)]),
        obstacle(15, "parkedVehicle", [(0, 60.0, 8.0, 0.0, 0.0)], tag="staticObstacle"),
    ]
    crossing = lanelet(3, [(70, 10), (70, -10)], [(74, 10), (74, -10)], types=("crosswalk",))
    path = write_xml(tmp_path / "a.xml", scenario_xml(obstacles, [*ROAD, crossing], dt=0.1))
    (scene,) = load_scenes("commonroad", str(path), fit=EXACT_FIT)
    assert scene.scene_id == "ZAM_Test-1_1_T-1" and scene.dt == pytest.approx(0.1)
    assert scene.agent_ids == ["10", "11", "12", "13", "14"]  # the static obstacle is no agent
    assert scene.agent_types == ["vehicle", "vehicle", "cyclist", "pedestrian", "other"]
    np.testing.assert_allclose(scene.extents[:4], [[4.5, 1.8], [12.0, 2.5], [4.5, 1.8], [0.7, 0.7]])
    a = agent(scene, "10")
    np.testing.assert_allclose(scene.states[a, :, 0], np.arange(20) * 1.0, atol=1e-6)
    np.testing.assert_allclose(scene.states[a, :, 2], 10.0, atol=1e-5)
    k = agent(scene, "12")
    assert scene.valid[k].tolist() == [5 <= t < 15 for t in range(20)]
    np.testing.assert_allclose(scene.states[agent(scene, "13"), :8, 3], math.pi / 2, atol=1e-9)
    assert [lane.lane_id for lane in scene.map.lanes] == ["1", "2"]
    np.testing.assert_allclose(scene.map.lanes[0].centerline, [[0, 0], [50, 0]])
    np.testing.assert_allclose(scene.map.lanes[1].left_boundary, [[50, 2], [100, 2]])
    assert len(scene.map.drivable_areas) == 2 and len(scene.map.crossings) == 1
    assert shapely.Polygon(scene.map.crossings[0]).area == pytest.approx(80.0)
    # 10 and 11 are within 30 m on all 20 steps (the cyclist and the train do not count):
    # a tie, to the lower id
    assert scene.ego_id == "10"


# --------------------------------------------------------------------------------- resampling


def tracks(dt, positions, yaw, valid, types=None) -> Tracks:
    positions, yaw, valid = (np.asarray(v, dtype=float) for v in (positions, yaw, valid))
    n = positions.shape[0]
    return Tracks(
        dt,
        positions,
        yaw,
        valid.astype(bool),
        [str(k) for k in range(n)],
        types or ["vehicle"] * n,
        np.full((n, 2), 2.0),
    )


def test_resampling_keeps_recorded_stamps_and_interpolates_between():
    xy = np.array([[[0.0, 0.0], [2.0, 1.0], [4.0, 4.0], [7.0, 5.0]]])
    out = resample(tracks(0.2, xy, [[3.0, -3.0, -2.0, -2.5]], [[1, 1, 1, 1]]), 0.1)
    assert out.dt == 0.1 and out.valid.shape == (1, 7) and out.valid.all()
    assert np.array_equal(out.positions[0, ::2], xy[0])  # recorded stamps: bit for bit
    np.testing.assert_allclose(out.positions[0, 1::2], (xy[0, :-1] + xy[0, 1:]) / 2)
    # 3.0 -> -3.0 turns 0.28 rad through ±π, not 6 rad through 0
    assert abs(abs(out.yaw[0, 1]) - math.pi) < 1e-9
    np.testing.assert_allclose(out.yaw[0, ::2], [3.0, -3.0, -2.0, -2.5])
    np.testing.assert_allclose(out.yaw[0, 3], -2.5)


def test_resampling_004_to_01_and_gaps():
    steps = np.arange(11)  # 0 .. 0.4 s at 0.04 s
    xy = np.stack([steps * 0.4, np.zeros(11)], -1)[None]  # 10 m/s
    valid = np.ones((1, 11), dtype=bool)
    valid[0, 7] = False  # 0.28 s missing: 0.3 s (between 0.28 and 0.32) is not observed
    out = resample(tracks(0.04, xy, np.zeros((1, 11)), valid), 0.1)
    assert out.valid.shape == (1, 5)  # 0, 0.1, 0.2, 0.3, 0.4
    assert out.valid[0].tolist() == [True, True, True, False, True]
    np.testing.assert_allclose(out.positions[0, [0, 1, 2, 4], 0], [0.0, 1.0, 2.0, 4.0])


def test_resampling_to_a_coarser_grid_takes_every_other_sample():
    xy = np.cumsum(np.ones((1, 9, 2)), axis=1)
    out = resample(tracks(0.1, xy, np.zeros((1, 9)), np.ones((1, 9))), 0.2)
    assert np.array_equal(out.positions[0], xy[0, ::2])


# ---------------------------------------------------------------------------------- ego rule


def test_ego_is_the_vehicle_with_most_neighbours_ties_to_the_lowest_id():
    # vehicles 10 at x=0, 9 at x=20, 11 at x=45 (25 m from 9, 45 m from 10); pedestrian 5 at
    # x=-15 is near 10 only, and does not count: 9 has 2 neighbours per step, 10 and 11 one
    x = np.array([0.0, 20.0, 45.0, -15.0])
    xy = np.stack([np.repeat(x[:, None], 3, 1), np.zeros((4, 3))], -1)
    t = Tracks(
        0.1,
        xy,
        np.zeros((4, 3)),
        np.ones((4, 3), bool),
        ["10", "9", "11", "5"],
        ["vehicle", "vehicle", "vehicle", "pedestrian"],
        np.ones((4, 2)),
    )
    assert pick_ego(t, 30.0) == "9"
    # without 11, 9 and 10 tie (the pedestrian would break it for 10): lowest id as a number
    two = Tracks(
        0.1,
        xy[[0, 1, 3]],
        t.yaw[:3],
        t.valid[:3],
        ["10", "9", "5"],
        ["vehicle", "vehicle", "pedestrian"],
        np.ones((3, 2)),
    )
    assert pick_ego(two, 30.0) == "9"
    # samples where a vehicle is not observed do not count: 4, 5, 6 are > 30 m apart; 7 is
    # observed far away once, then its padding sits 25 m from each of them
    xy = np.zeros((4, 3, 2))
    xy[:3] = np.array([[-25.0, 0.0], [25.0, 0.0], [0.0, 25.0]])[:, None]
    xy[3, 0] = (1000.0, 0.0)
    valid = np.ones((4, 3), dtype=bool)
    valid[3, 1:] = False
    hidden = Tracks(
        0.1, xy, np.zeros((4, 3)), valid, ["4", "5", "6", "7"], ["vehicle"] * 4, np.ones((4, 2))
    )
    assert pick_ego(hidden, 30.0) == "4"
    assert pick_ego(t, 30.0, candidates=np.array([True, False, True, True])) == "10"
    assert pick_ego(t, 30.0, candidates=np.array([False, False, False, True])) is None


@needs_reader
def test_ego_rule_through_the_reader(tmp_path):
    obstacles = [
        straight(10, x0=0.0),
        straight(9, x0=20.0),
        straight(11, x0=45.0),
        obstacle(
            5, "pedestrian", [(k, -15.0, 0.0, 0.0, 0.0) for k in range(20)], shape=("circle", 0.3)
        ),
    ]
    path = write_xml(tmp_path / "ego.xml", scenario_xml(obstacles))
    assert load_scenes("commonroad", str(path))[0].ego_id == "9"
    path = write_xml(tmp_path / "tie.xml", scenario_xml([obstacles[i] for i in (0, 1, 3)]))
    assert load_scenes("commonroad", str(path))[0].ego_id == "9"
    assert load_scenes("commonroad", str(path), ego_radius=10.0)[0].ego_id == "9"


@needs_reader
def test_parked_and_off_road_vehicles_are_not_the_ego(tmp_path):
    # 10 and 40 drive along the lanelets (y in [-2, 2]) 40 m apart; 3 is parked on the road
    # between them, 4 drives beside the road at y = 8. Neighbours within 30 m over the 20 steps:
    # 4: 60 (10, 40 and 3 on every step), 3: 51, 10: 40 (3 and 4), 40: 31 (4, 3 on 11 steps)
    obstacles = [
        straight(10, x0=0.0),
        straight(40, x0=40.0),
        obstacle(3, "car", [(k, 20.0, 0.0, 0.0, 0.0) for k in range(20)]),
        straight(4, x0=20.0, y=8.0),
    ]
    path = write_xml(tmp_path / "parked.xml", scenario_xml(obstacles))
    assert load_scenes("commonroad", str(path))[0].ego_id == "10"
    # with no vehicle driving on the lanelets the vehicles that move are the candidates, and
    # with none moving, all of them
    path = write_xml(tmp_path / "beside.xml", scenario_xml([obstacles[2], obstacles[3]]))
    assert load_scenes("commonroad", str(path))[0].ego_id == "4"
    still = [obstacles[2], obstacle(5, "car", [(k, 24.0, 8.0, 0.0, 0.0) for k in range(20)])]
    path = write_xml(tmp_path / "still.xml", scenario_xml(still))
    assert load_scenes("commonroad", str(path))[0].ego_id == "3"


def test_ego_candidates_need_5_m_of_travel_and_half_the_samples_on_a_lane():
    # 0 moves 4.9 m, 1 moves 5 m; 2 moves 10 m with 2 of its 4 samples on the square, 3 with 1
    x = np.array([[0, 1, 2, 4.9], [0, 1, 2, 5.0], [-5, -1, 1, 5], [-9, -5, -1, 1]])
    xy = np.stack([x, np.zeros_like(x)], -1)
    t = tracks(0.1, xy, np.zeros((4, 4)), np.ones((4, 4)))
    square = SceneMap([np.array([[0.0, -2.0], [6.0, -2.0], [6.0, 2.0], [0.0, 2.0]])])
    grid = np.ones((4, 4), dtype=bool)
    assert ego_candidates(t, square, grid).tolist() == [False, True, True, False]
    # not observed on the output grid, not a vehicle: never a candidate
    grid[1] = False
    assert ego_candidates(t, square, grid).tolist() == [False, False, True, False]
    walker = Tracks(
        **{**t.__dict__, "agent_types": ["vehicle", "vehicle", "pedestrian", "cyclist"]}
    )
    assert ego_candidates(walker, square, np.ones((4, 4), bool)).tolist() == [
        False,
        True,
        False,
        False,
    ]
    # no lanes: the vehicles that move
    assert ego_candidates(t, SceneMap(), np.ones((4, 4), bool)).tolist() == [
        False,
        True,
        True,
        True,
    ]


@needs_reader
def test_dt_option(tmp_path):
    path = write_xml(tmp_path / "a.xml", scenario_xml([straight(101, dt=0.2)], dt=0.2))
    assert load_scenes("commonroad", str(path))[0].num_steps == 39
    for native in (0, "native", "NATIVE"):
        scene = load_scenes("commonroad", str(path), dt=native)[0]
        assert scene.dt == pytest.approx(0.2) and scene.num_steps == 20
    scene = load_scenes("commonroad", str(path), dt=0.4)[0]
    assert scene.dt == pytest.approx(0.4) and scene.num_steps == 10
    for bad in (-0.1, "fast", True, float("nan"), None):
        with pytest.raises(RacbfError, match="dt: expected"):
            load_scenes("commonroad", str(path), dt=bad)
    with pytest.raises(RacbfError, match="ego_radius"):
        load_scenes("commonroad", str(path), ego_radius=0)


# ------------------------------------------------------------------------ shared real scenarios


def raw_scenario(file: Path) -> dict:
    """The XML's header, dynamic obstacles and lanelets, read with ElementTree only."""
    root = ET.parse(file).getroot()
    dynamic = root.findall("dynamicObstacle") + [  # 2020a / 2018b
        ob for ob in root.findall("obstacle") if ob.findtext("role") == "dynamic"
    ]
    obstacles = {}
    for ob in dynamic:
        rows = []
        for s in [ob.find("initialState"), *ob.findall("trajectory/state")]:
            speed = s.findtext("velocity/exact")
            rows.append(
                [
                    int(s.findtext("time/exact")),
                    float(s.findtext("position/point/x")),
                    float(s.findtext("position/point/y")),
                    float(s.findtext("orientation/exact")),
                    float(speed) if speed is not None else math.nan,
                ]
            )
        rect = ob.find("shape/rectangle")
        size = (
            (float(rect.findtext("length")), float(rect.findtext("width")))
            if rect is not None
            else (2 * float(ob.findtext("shape/circle/radius")),) * 2
        )
        obstacles[ob.get("id")] = {
            "type": ob.findtext("type"),
            "size": size,
            "rows": np.array(rows),
        }

    def points(ll, tag):
        return np.array(
            [[float(p.findtext("x")), float(p.findtext("y"))] for p in ll.findall(f"{tag}/point")]
        )

    lanelets = {
        ll.get("id"): {
            "left": points(ll, "leftBound"),
            "right": points(ll, "rightBound"),
            "types": [t.text for t in ll.findall("laneletType")],
        }
        for ll in root.findall("lanelet")
    }
    return {
        "id": root.get("benchmarkID"),
        "dt": float(root.get("timeStepSize")),
        "obstacles": obstacles,
        "lanelets": lanelets,
    }


@pytest.fixture(scope="module")
def shared_files() -> list[Path]:
    if not SHARED.is_dir():
        pytest.skip(f"shared CommonRoad data not found at {SHARED}")
    if find_spec("commonroad") is None:
        pytest.skip("commonroad-io is not installed (extra [commonroad])")
    return sorted(SHARED.rglob("*.xml"))


@pytest.fixture(scope="module")
def shared(shared_files):
    """(scenes by id, skipped-file log lines, raw XML by id) of the whole shared folder."""
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = logging.getLogger("racbf.data.sources.commonroad")
    logger.addHandler(handler)
    try:
        scenes = load_scenes("commonroad", str(SHARED), window_s=0)  # whole recordings
    finally:
        logger.removeHandler(handler)
    raws = {raw["id"]: raw for raw in map(raw_scenario, shared_files)}
    return {s.scene_id: s for s in scenes}, [r.getMessage() for r in records], raws


def at_stamps(scene, raw, ob):
    """(agent row, recorded rows, grid steps) of the recorded samples that fall on the grid."""
    first = min(int(o["rows"][:, 0].min()) for o in raw["obstacles"].values())
    seconds = (ob["rows"][:, 0] - first) * raw["dt"]
    grid = np.round(seconds / scene.dt).astype(int)
    on = np.abs(grid * scene.dt - seconds) < 1e-6
    return ob["rows"][on], grid[on]


def test_every_shared_file_loads_or_is_skipped_with_one_line(shared, shared_files):
    scenes, skipped, raws = shared
    assert len(scenes) + len(skipped) == len(shared_files) == 54
    assert all("\n" not in line and ".xml" in line for line in skipped)
    assert skipped == []  # commonroad-io 2022.1 reads all of them, 2018b and 2020a alike
    assert set(scenes) == set(raws)  # scene ids are the benchmarkID attributes
    assert "DEU_AAH4-0_66_T-1" in scenes
    assert {s.dt for s in scenes.values()} == {0.1}


def test_shared_agents_types_and_extents_match_the_xml(shared):
    scenes, _, raws = shared
    for sid, raw in raws.items():
        scene = scenes[sid]
        assert set(scene.agent_ids) == set(raw["obstacles"]), sid
        for oid, ob in raw["obstacles"].items():
            a = agent(scene, oid)
            assert scene.agent_types[a] == XML_TYPES[ob["type"]], (sid, oid)
            assert tuple(scene.extents[a]) == ob["size"], (sid, oid)


def test_shared_states_match_the_xml_at_the_recorded_stamps(shared):
    scenes, _, raws = shared
    all_pos, all_yaw, all_speed = [], [], []
    for sid, raw in raws.items():
        scene = scenes[sid]
        pos, yaw, speed = [], [], []
        for oid, ob in raw["obstacles"].items():
            a = agent(scene, oid)
            rows, grid = at_stamps(scene, raw, ob)
            assert scene.valid[a, grid].all(), (sid, oid)
            state = scene.states[a, grid]
            pos += list(np.hypot(*(state[:, :2] - rows[:, 1:3]).T))
            moving = np.abs(state[:, 2]) > 2.0
            turn = (state[moving, 3] - rows[moving, 3] + np.pi) % (2 * np.pi) - np.pi
            yaw += list(np.degrees(np.abs(turn)))
            has = np.isfinite(rows[:, 4])
            speed += list(np.abs(np.abs(state[has, 2]) - np.abs(rows[has, 4])))
        # the Bézier fit smooths NGSIM's noise, so these are loose per file, tight overall
        assert np.median(pos) < 0.1 and max(pos) < 2.0, sid
        assert not yaw or np.median(yaw) < 1.0, sid
        # DEU_MONAWest (1 s long): every initial state lies one step's travel behind (a data
        # quirk), which bends the ends of the fits: median 0.5 m/s there, < 0.25 elsewhere
        assert np.median(speed) < 0.6, sid
        all_pos += pos
        all_yaw += yaw
        all_speed += speed
    assert np.percentile(all_pos, 99) < 0.25
    assert np.percentile(all_yaw, 95) < 3.0
    assert np.percentile(all_speed, 95) < 0.75


def unrepeated(points: np.ndarray) -> np.ndarray:
    """``points [P, 2]`` less each point equal to the one before it."""
    return np.array([p for k, p in enumerate(points) if k == 0 or tuple(p) != tuple(points[k - 1])])


def test_shared_lanes_are_the_lanelets_in_driving_direction(shared):
    scenes, _, raws = shared
    agree_all = []
    for sid, raw in raws.items():
        lanes = {lane.lane_id: lane for lane in scenes[sid].map.lanes}
        assert set(lanes) == set(raw["lanelets"]), sid  # no crosswalk lanelets in these files
        for lid, ll in raw["lanelets"].items():
            assert np.array_equal(lanes[lid].left_boundary, unrepeated(ll["left"])), (sid, lid)
            assert np.array_equal(lanes[lid].right_boundary, unrepeated(ll["right"])), (sid, lid)
            if len(ll["left"]) == len(ll["right"]):
                centre = unrepeated((ll["left"] + ll["right"]) / 2)
                np.testing.assert_allclose(lanes[lid].centerline, centre, atol=1e-9)
            assert np.all(np.hypot(*np.diff(lanes[lid].centerline, axis=0).T) > 0), (sid, lid)
        # moving vehicles go along the direction of their nearest lanelet's centreline
        scene = scenes[sid]
        lines = np.array([shapely.LineString(lane.centerline) for lane in lanes.values()])
        agree = []
        for a in np.nonzero(np.asarray(scene.agent_types) == "vehicle")[0]:
            moving = scene.valid[a] & (np.abs(scene.states[a, :, 2]) > 2.0)
            for x, y, v, theta in scene.states[a, moving][::5]:
                point = shapely.Point(x, y)
                line = lines[int(np.argmin(shapely.distance(lines, point)))]
                s = line.project(point)
                p0, p1 = (
                    line.interpolate(max(s - 0.5, 0.0)),
                    line.interpolate(min(s + 0.5, line.length)),
                )
                tangent = math.atan2(p1.y - p0.y, p1.x - p0.x)
                agree.append(
                    math.cos(theta - tangent) * math.copysign(1.0, v) > math.cos(math.pi / 4)
                )
        assert not agree or np.mean(agree) > 0.75, sid
        agree_all += agree
    assert np.mean(agree_all) > 0.95


def raw_neighbour_counts(raw: dict, vehicles: list[str]) -> dict[str, int]:
    """Other vehicles within 30 m of each vehicle, summed over the file's own steps."""
    where = {}  # (obstacle, step) -> xy
    for oid in vehicles:
        for step, x, y, *_ in raw["obstacles"][oid]["rows"]:
            where[oid, int(step)] = (x, y)
    count = dict.fromkeys(vehicles, 0)
    for (oid, step), (x, y) in where.items():
        for other in vehicles:
            if other != oid and (other, step) in where:
                ox, oy = where[other, step]
                count[oid] += math.hypot(x - ox, y - oy) <= 30.0
    return count


def raw_driving(raw: dict, oid: str) -> tuple[float, float]:
    """(farthest distance from the first recorded centre, m; share of recorded centres on a
    lanelet that is driven on) of one obstacle, from the XML: lanelet = left bound, then the
    right bound backwards."""
    rows = raw["obstacles"][oid]["rows"]
    xy = rows[np.argsort(rows[:, 0]), 1:3]
    travel = float(np.hypot(*(xy - xy[0]).T).max())
    if "polygons" not in raw:
        raw["polygons"] = [
            shapely.make_valid(shapely.Polygon(np.concatenate([ll["left"], ll["right"][::-1]])))
            for ll in raw["lanelets"].values()
            if not {"crosswalk", "sidewalk"} & set(ll["types"])
        ]
    on = np.zeros(len(xy), dtype=bool)
    for polygon in raw["polygons"]:
        on |= shapely.intersects_xy(polygon, xy[:, 0], xy[:, 1])
    return travel, float(on.mean())


def by_neighbours(raw: dict) -> list[str]:
    """The vehicles of ``raw``, most neighbours first, ties by id."""
    vehicles = [o for o, ob in raw["obstacles"].items() if XML_TYPES[ob["type"]] == "vehicle"]
    count = raw_neighbour_counts(raw, vehicles)
    return sorted(vehicles, key=lambda oid: (-count[oid], int(oid)))


def drives(raw: dict, oid: str) -> bool:
    travel, on_lanes = raw_driving(raw, oid)
    return travel >= 5.0 and on_lanes >= 0.5


def test_shared_ego_is_the_vehicle_with_most_neighbours_that_drives(shared):
    scenes, _, raws = shared
    for sid, raw in raws.items():
        # every shared file has a vehicle that drives on its lanelets: no fallback here
        expected = next(oid for oid in by_neighbours(raw) if drives(raw, oid))
        assert scenes[sid].ego_id == expected, sid


def test_shared_ind_ego_moves_on_the_lanelets_not_the_parked_car(shared):
    """inD (Aachen): the vehicle with the most neighbours is parked."""
    scenes, _, raws = shared
    ind = [sid for sid in raws if sid.startswith(("DEU_Aachen", "DEU_AAH"))]
    assert len(ind) == 5
    parked_winner = {}
    for sid in ind:
        travel, on_lanes = raw_driving(raws[sid], scenes[sid].ego_id)
        assert travel >= 5.0 and on_lanes >= 0.5, (sid, travel, on_lanes)
        parked_winner[sid] = raw_driving(raws[sid], by_neighbours(raws[sid])[0])
    # without the rule the ego would move less than 5 m in every file, and be off the
    # lanelets in Heckstrasse
    assert all(travel < 5.0 for travel, _ in parked_winner.values()), parked_winner
    assert parked_winner["DEU_AachenHeckstrasse-1_30520_T-539"][1] < 0.5


@pytest.mark.parametrize(
    "name",
    [
        "DEU_AachenBendplatz/DEU_AachenBendplatz-1_80_T-19.xml",
        "DEU_MONAWest/DEU_MONAWest-2_200141182_T-148.xml",
    ],
)
def test_shared_file_resampled_to_01_keeps_the_recorded_positions(shared_files, name):
    """0.2 s and 0.04 s files on the 0.1 s grid, with fits that interpolate their samples."""
    file = SHARED / name
    raw = raw_scenario(file)
    (scene,) = load_scenes("commonroad", str(file), fit=EXACT_FIT)
    (native,) = load_scenes("commonroad", str(file), fit=EXACT_FIT, dt="native")
    assert scene.dt == pytest.approx(0.1) and native.dt == pytest.approx(raw["dt"])
    for oid, ob in raw["obstacles"].items():
        a = agent(scene, oid)
        rows, grid = at_stamps(scene, raw, ob)
        np.testing.assert_allclose(scene.states[a, grid, :2], rows[:, 1:3], atol=1e-6)
        # every grid time: linear interpolation of the recorded positions
        first = min(int(o["rows"][:, 0].min()) for o in raw["obstacles"].values())
        seconds = (ob["rows"][:, 0] - first) * raw["dt"]
        for axis in (0, 1):
            np.testing.assert_allclose(
                scene.states[a, scene.valid[a], axis],
                np.interp(scene.timestamps[scene.valid[a]], seconds, ob["rows"][:, 1 + axis]),
                atol=1e-6,
            )
        k = agent(native, oid)
        np.testing.assert_allclose(
            native.states[k, native.valid[k], :2], ob["rows"][:, 1:3], atol=1e-6
        )
