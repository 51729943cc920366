"""Table 1 on real logged scenes: CommonRoad windows (NGSIM US-101, inD Aachen) in closed loop.

Expected values are read from the raw XML with ElementTree, independently of the adapter.
"""

from __future__ import annotations

import csv
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import shapely
import torch

from racbf.agents.nominal import follow_nominal
from racbf.data import load_scenes
from racbf.pipelines.evaluate import log_scenarios, scenario_sources
from racbf.sim.metrics import FAULT_KEYS
from racbf.sim.rollout import rollout

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "commonroad"
TINY = DATA / "USA_US101" / "USA_US101-10_2_T-1.xml"  # 2.7 s, 11 cars: one window
LONG = DATA / "USA_US101" / "USA_US101-2_1_T-1.xml"  # 10.4 s: windows @0 and @0.4
OVERLAP = DATA / "USA_Peach" / "USA_Peach-2_1_T-1.xml"  # window @0.5: the ego over car 500
PEDESTRIANS = DATA / "DEU_AachenFrankenburg" / "DEU_AachenFrankenburg-1_2120_T-39.xml"


@pytest.fixture(scope="module", autouse=True)
def shared():
    if not DATA.is_dir():
        pytest.skip(f"shared CommonRoad data not found at {DATA}")


def xml_tracks(path: Path) -> dict[str, tuple[str, dict[float, np.ndarray]]]:
    """{obstacle id: (type, {time s: (x, y, θ)})} of the dynamic obstacles; time 0 is
    the earliest time step of any obstacle (the adapter's documented clock)."""
    root = ET.parse(path).getroot()
    dt = float(root.get("timeStepSize"))
    raw = {}
    for obstacle in root:
        if obstacle.tag not in ("obstacle", "dynamicObstacle"):
            continue
        if obstacle.tag == "obstacle" and obstacle.findtext("role") != "dynamic":
            continue
        states = [obstacle.find("initialState"), *obstacle.findall("trajectory/state")]
        raw[obstacle.get("id")] = (
            obstacle.findtext("type"),
            {
                int(s.findtext("time/exact")): np.array(
                    [
                        float(s.findtext("position/point/x")),
                        float(s.findtext("position/point/y")),
                        float(s.findtext("orientation/exact")),
                    ]
                )
                for s in states
            },
        )
    first = min(k for _, track in raw.values() for k in track)
    tracks = {
        i: (kind, {round((k - first) * dt, 6): v for k, v in track.items()})
        for i, (kind, track) in raw.items()
    }
    return tracks


def run_cli(monkeypatch, *args: str) -> int:
    from racbf.cli import main

    monkeypatch.setattr(sys, "argv", ["racbf", *args])
    with pytest.raises(SystemExit) as exit_info:
        main()
        raise SystemExit(0)
    return int(exit_info.value.code or 0)


@pytest.fixture(scope="module")
def state_only_run(tmp_path_factory):
    """A RUN directory with an untrained state-only γ network (the real loading path)."""
    from racbf.learn.checkpoint import save_state_dict
    from racbf.learn.config import TrainConfig, config_to_yaml
    from racbf.learn.model import GammaNet, ModelConfig

    run = tmp_path_factory.mktemp("run")
    config = TrainConfig(model=ModelConfig(encoder="none"))
    torch.manual_seed(0)
    save_state_dict(GammaNet(config.model, len(config.raster.channels)), run / "model.pt")
    (run / "config.yaml").write_text(config_to_yaml(config))
    violation = {"worst_case": 0.4, "even_split": 0.1, "learned": 0.09}
    (run / "metrics.json").write_text(json.dumps({"validation_constraint_violation": violation}))
    return run


def test_evaluate_command_on_a_real_window(tmp_path, monkeypatch, state_only_run):
    out = tmp_path / "E"
    code = run_cli(
        monkeypatch,
        "evaluate",
        "--model",
        str(state_only_run),
        "--source",
        "commonroad",
        "--path",
        str(TINY),
        "--scenarios",
        "5",  # more than the file has: all of its (one) window
        "--methods",
        "none,even_split,learned",
        "--gifs",
        "0",
        "--out",
        str(out),
    )
    assert code == 0
    summary = json.loads((out / "closed_loop.json").read_text())
    assert summary["scenarios"] == 1
    assert str(state_only_run) in summary["judge"]["gamma"]
    for method in ("none", "even_split", "learned"):
        m = summary["methods"][method]
        for keys in FAULT_KEYS.values():
            assert sum(m[k] for k in keys.values()) == pytest.approx(m["collision_rate"])
        assert m["distance_covered"] > 10.0  # 2.7 s of a freeway car
    rows = list(csv.DictReader((out / "scenarios.csv").read_text().splitlines()))
    assert [r["scenario_id"] for r in rows] == ["USA_US101-10_2_T-1"] * 3
    assert "Collisions, ego at fault (RA-CBF)" in (out / "closed_loop.md").read_text()
    collided = sum(int(r["collided"]) for r in rows)
    assert len(json.loads((out / "collisions.json").read_text())["collisions"]) == collided


def _box(x: float, y: float, theta: float, length: float, width: float) -> shapely.Polygon:
    c, s = np.cos(theta), np.sin(theta)
    half = [(length / 2, width / 2), (-length / 2, width / 2), (-length / 2, -width / 2)]
    half.append((length / 2, -width / 2))
    return shapely.Polygon([(x + c * a - s * b, y + s * a + c * b) for a, b in half])


def test_a_window_whose_ego_starts_over_another_car_is_counted_apart(tmp_path, monkeypatch):
    """NGSIM Peachtree: in the window @0.5 the logged ego's box overlaps car 500's at t = 0, so
    every method collides at once; the window is left out of the collision rates."""
    windows = log_scenarios(scenario_sources(["commonroad"], [str(OVERLAP)]), 9)
    assert [w.scene_id for w in windows] == ["USA_Peach-2_1_T-1@0", "USA_Peach-2_1_T-1@0.5"]
    late = windows[1]
    boxes = {
        a: _box(*late.states[k, 0, [0, 1, 3]], *late.extents[k])
        for k, a in enumerate(late.agent_ids)
        if a in ("ego", "500")
    }
    assert boxes["ego"].intersection(boxes["500"]).area > 0.05  # shapely, not the rollout's test
    out = tmp_path / "ev"
    args = ("--source", "commonroad", "--path", str(OVERLAP), "--scenarios", "2")
    code = run_cli(
        monkeypatch,
        "evaluate",
        *args,
        "--methods",
        "none,worst_case",
        "--gifs",
        "0",
        "--out",
        str(out),
    )
    assert code == 0
    summary = json.loads((out / "closed_loop.json").read_text())
    assert summary["scenarios"] == 2
    for method in ("none", "worst_case"):
        m = summary["methods"][method]
        assert (m["starts_in_collision"], m["collision_scenarios"]) == (1, 1)
        assert m["collision_rate"] == 0.0  # the window @0 is driven without a collision
        for keys in FAULT_KEYS.values():
            assert sum(m[k] for k in keys.values()) == pytest.approx(m["collision_rate"])
    rows = list(csv.DictReader((out / "scenarios.csv").read_text().splitlines()))
    late_rows = [r for r in rows if r["scenario_id"].endswith("@0.5")]
    assert [(r["collided"], r["collision_time"]) for r in late_rows] == [("1", "0.0")] * 2
    assert all(r["starts_in_collision"] == "1.0000" for r in late_rows)
    records = json.loads((out / "collisions.json").read_text())["collisions"]
    assert [r["starts_in_collision"] for r in records] == [True, True]
    assert (
        "| Scenarios starting in collision (out of the collision rates) | 1 | 1 |"
        in (out / "closed_loop.md").read_text()
    )


def test_windows_in_a_fixed_order_and_all_when_fewer():
    pairs = scenario_sources(["commonroad", "commonroad"], [str(LONG), str(TINY)])
    ids = [s.scene_id for s in log_scenarios(pairs, 99)]
    assert ids == ["USA_US101-2_1_T-1@0", "USA_US101-2_1_T-1@0.4", "USA_US101-10_2_T-1"]
    assert [s.scene_id for s in log_scenarios(pairs, 2)] == ids[:2]
    assert all(s.ego_id == "ego" and "ego" in s.agent_ids for s in log_scenarios(pairs, 3))


def test_a_window_that_starts_at_0_4_s_replays_the_log_from_there():
    raw_ego = load_scenes("commonroad", str(LONG))[1].ego_id  # the adapter's documented pick
    window = log_scenarios([("commonroad", str(LONG))], 2)[1]
    assert window.timestamps[0] == pytest.approx(0.4)
    tracks = xml_tracks(LONG)
    result = rollout(window, follow_nominal, others="replay")
    ego_track = tracks[raw_ego][1]
    # the adapter fits the noisy NGSIM positions (up to 0.44 m off the raw ones; 0.1 s late
    # would be 1.5 m at this car's 15 m/s)
    np.testing.assert_allclose(result.ego_states[0, :2], ego_track[0.4][:2], atol=0.5)
    assert result.ego_states[0, 3] == pytest.approx(ego_track[0.4][2], abs=0.05)
    last = max(t for t in ego_track if t <= 10.4 + 1e-9)
    assert len(result.times) - 1 == round(min(10.0, last - 0.4) / 0.1)
    scene = result.scene
    errors = []  # replayed position vs the raw XML at the same recording time
    for agent, (_, track) in tracks.items():
        if agent == raw_ego or agent not in scene.agent_ids:
            continue
        a = scene.agent_ids.index(agent)
        for k in np.flatnonzero(scene.valid[a]):
            t = round(0.4 + k * 0.1, 6)
            if t in track:
                errors.append(np.linalg.norm(scene.states[a, k, :2] - track[t][:2]))
    assert len(errors) > 1000
    assert np.median(errors) < 0.1 and max(errors) < 0.5


def test_reactive_others_keep_to_their_logged_paths_and_pedestrians_replay():
    tracks = xml_tracks(PEDESTRIANS)
    scene = log_scenarios([("commonroad", str(PEDESTRIANS))], 1)[0]
    result = rollout(scene, follow_nominal, others="idm")
    recorded = result.scene
    walkers = cars = 0
    for agent, (kind, track) in tracks.items():
        if agent not in recorded.agent_ids:
            continue
        a = recorded.agent_ids.index(agent)
        steps = np.flatnonzero(recorded.valid[a])
        logged = np.array([track[t][:2] for t in sorted(track)])
        if kind == "pedestrian":  # replayed as logged, at the logged times
            for k in steps:
                t = round(k * 0.1, 6)
                if t in track:
                    np.testing.assert_allclose(recorded.states[a, k, :2], track[t][:2], atol=0.1)
            walkers += 1
        elif kind == "car" and np.linalg.norm(logged[-1] - logged[0]) > 5.0:
            path = shapely.LineString(logged)
            off = [path.distance(shapely.Point(p)) for p in recorded.states[a, steps, :2]]
            assert max(off) < 0.3  # on the logged path, at its own (IDM) speed
            cars += 1
    # the ego (a car that drives: CommonRoad's pick excludes parked cars) is not traffic
    assert walkers == 6 and cars >= 4
