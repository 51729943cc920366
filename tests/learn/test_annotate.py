"""SceneGamma and `racbf responsibility` (racbf.learn.annotate)."""

from __future__ import annotations

import csv
import hashlib

import numpy as np
import pytest
import torch

from racbf.barrier import pairwise_barrier
from racbf.data import pairs
from racbf.data.raster import RasterConfig
from racbf.learn.annotate import CSV_COLUMNS, SceneGamma, annotate, write_csv
from racbf.learn.config import TrainConfig
from racbf.learn.deploy import load_gamma_model
from racbf.learn.model import ModelConfig
from racbf.learn.train import fit
from tests.learn.scenes import traffic_scene
from tests.learn.test_train import cli, rates_of

EXPECTED_COLUMNS = [
    "scene_id",
    "t",
    "step",
    "agent_i",
    "agent_j",
    "type_i",
    "type_j",
    "gamma_i",
    "gamma_j",
    "h",
    "constraint_i",
    "constraint_j",
    "even_split_i",
    "even_split_j",
    "worst_case_i",
    "worst_case_j",
    "speed_i",
    "speed_j",
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    scenes = [traffic_scene(k, agents=4, steps=10) for k in range(3)]
    rows = [pairs(s) for s in scenes]
    fit(
        scenes,
        rows,
        root / "mlp",
        TrainConfig(model=ModelConfig(encoder="none"), epochs=2),
        progress=False,
    )
    cnn = TrainConfig(
        model=ModelConfig(encoder="small_cnn", feature_dim=32),
        raster=RasterConfig(size_px=32, resolution_m_per_px=2.0),
        epochs=1,
    )
    fit(scenes, rows, root / "cnn", cnn, progress=False)
    lanes = ModelConfig(encoder="none", lane_features=True, type_features=True)
    fit(scenes, rows, root / "lanes", TrainConfig(model=lanes, epochs=2), progress=False)
    return root


def test_predictor_views_chunks_and_frames(runs):
    scene = traffic_scene(7, agents=5, steps=8)
    rows = pairs(scene)
    for name in ("mlp", "cnn", "lanes"):
        p = SceneGamma(load_gamma_model(runs / name))
        g_i, g_j = p(scene, rows[:, 2], rows[:, 0], rows[:, 1])
        assert g_i.dtype == np.float64 and g_i.shape == (len(rows),)
        h_j, h_i = p(scene, rows[:, 2], rows[:, 1], rows[:, 0])
        assert np.allclose(g_i, h_i, atol=1e-6) and np.allclose(g_j, h_j, atol=1e-6)
        p.chunk_pairs = 3
        c_i, c_j = p(scene, rows[:, 2], rows[:, 0], rows[:, 1])
        assert np.allclose(g_i, c_i, atol=1e-6) and np.allclose(g_j, c_j, atol=1e-6)
        assert bool((g_i + g_j >= 0).all())  # projected pair output, the default


def test_state_only_gamma_is_invariant_to_the_world_frame(runs):
    scene = traffic_scene(8, agents=4, steps=5, with_map=False)
    rows = pairs(scene)
    moved = scene.states.copy()
    angle, shift = 1.1, np.array([30.0, -12.0])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    moved[..., :2] = scene.states[..., :2] @ rot.T + shift
    moved[..., 3] += angle
    from dataclasses import replace

    p = SceneGamma(load_gamma_model(runs / "mlp"))
    a = p(scene, rows[:, 2], rows[:, 0], rows[:, 1])
    b = p(replace(scene, states=moved), rows[:, 2], rows[:, 0], rows[:, 1])
    assert np.allclose(a[0], b[0], atol=1e-5) and np.allclose(a[1], b[1], atol=1e-5)


def test_lane_aware_gamma_is_invariant_to_the_world_frame(runs):
    """Rotating and shifting the agents *and the map* changes no lane feature, so no γ."""
    from dataclasses import replace

    from racbf.data.scene import Lane, SceneMap

    scene = traffic_scene(9, agents=4, steps=5)
    assert scene.map is not None and scene.map.lanes
    rows = pairs(scene)
    angle, shift = -0.7, np.array([-40.0, 25.0])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def move(xy):
        return None if xy is None else np.asarray(xy) @ rot.T + shift

    moved = scene.states.copy()
    moved[..., :2] = move(scene.states[..., :2])
    moved[..., 3] += angle
    lanes = [
        Lane(move(ln.centerline), move(ln.left_boundary), move(ln.right_boundary), ln.lane_id)
        for ln in scene.map.lanes
    ]
    areas = [move(a) for a in scene.map.drivable_areas]
    other = replace(scene, states=moved, map=SceneMap(areas, lanes, []))
    p = SceneGamma(load_gamma_model(runs / "lanes"))
    a = p(scene, rows[:, 2], rows[:, 0], rows[:, 1])
    b = p(other, rows[:, 2], rows[:, 0], rows[:, 1])
    assert np.allclose(a[0], b[0], atol=1e-5) and np.allclose(a[1], b[1], atol=1e-5)


def test_closed_loop_calls_reuse_the_map_and_match_fresh_predictors(runs):
    """γ of a scene that grows step by step on one map (a closed loop), with the cached map
    bitmap and lane index, equals γ from a predictor that builds them anew each time."""
    from dataclasses import replace

    scene = traffic_scene(10, agents=4, steps=8)
    for name in ("cnn", "lanes"):
        cached = SceneGamma(load_gamma_model(runs / name))
        for steps in (3, 5, 8):
            prefix = replace(
                scene,
                timestamps=scene.timestamps[:steps],
                states=scene.states[:, :steps],
                inputs=scene.inputs[:, :steps],
                valid=scene.valid[:, :steps],
            )
            rows = pairs(prefix)
            rows = rows[rows[:, 2] == steps - 1]
            a = cached(prefix, rows[:, 2], rows[:, 0], rows[:, 1])
            b = SceneGamma(load_gamma_model(runs / name))(
                prefix, rows[:, 2], rows[:, 0], rows[:, 1]
            )
            assert np.allclose(a[0], b[0], atol=2e-3) and np.allclose(a[1], b[1], atol=2e-3)


def test_annotation_table(runs, tmp_path):
    scene = traffic_scene(9, agents=4, steps=6)
    rows = pairs(scene)
    table = annotate(SceneGamma(load_gamma_model(runs / "cnn")), scene, rows)
    n = write_csv([table, table], tmp_path / "out.csv")
    with (tmp_path / "out.csv").open() as handle:
        read = list(csv.reader(handle))
    assert read[0] == EXPECTED_COLUMNS == list(CSV_COLUMNS) and n == 2 * len(rows) == len(read) - 1
    first = dict(zip(read[0], read[1], strict=True))
    i, j, t = rows[0]
    assert (first["scene_id"], first["step"], first["agent_i"], first["agent_j"]) == (
        scene.scene_id,
        str(t),
        scene.agent_ids[i],
        scene.agent_ids[j],
    )
    assert float(first["t"]) == 0.1 * t == pytest.approx(scene.timestamps[t])
    assert float(first["speed_i"]) == pytest.approx(scene.states[i, t, 2], abs=1e-12)
    assert float(first["speed_j"]) == pytest.approx(scene.states[j, t, 2], abs=1e-12)
    x = torch.as_tensor(scene.states)
    e = torch.as_tensor(scene.extents)
    h = pairwise_barrier(
        x[rows[:, 0], rows[:, 2]], x[rows[:, 1], rows[:, 2]], e[rows[:, 0]], e[rows[:, 1]]
    )
    assert np.allclose(table["h"], h.numpy())
    assert np.allclose(table["constraint_i"], table["even_split_i"] - table["gamma_i"])
    assert np.allclose(table["constraint_j"], table["even_split_j"] - table["gamma_j"])
    even = np.concatenate([table["even_split_i"], table["even_split_j"]])
    worst = np.concatenate([table["worst_case_i"], table["worst_case_j"]])
    assert ((even < 0).mean(), (worst < 0).mean()) == pytest.approx(rates_of(scene, rows))


def test_cli_on_the_shared_av2_scenario(runs, tmp_path, shared_data):
    scenario = shared_data / "av2" / "motion_forecasting"
    done = cli(
        "responsibility",
        "--model",
        str(runs / "mlp"),
        "--source",
        "av2",
        "--path",
        str(scenario),
        "--out",
        str(tmp_path / "r.csv"),
    )
    assert done.returncode == 0, done.stderr
    from racbf.data import load_scenes

    scenes = {s.scene_id: s for s in load_scenes("av2", str(scenario))}
    with (tmp_path / "r.csv").open() as handle:
        read = list(csv.reader(handle))
    assert read[0] == EXPECTED_COLUMNS
    assert len(read) - 1 == sum(len(pairs(s)) for s in scenes.values())
    for row in read[1:]:
        record = dict(zip(EXPECTED_COLUMNS, row, strict=True))
        scene = scenes[record["scene_id"]]
        assert float(record["t"]) == float(scene.timestamps[int(record["step"])])


def record_checksum(model):
    """``model.pt.sha256`` for the file ``model`` as it is now."""
    digest = hashlib.sha256(model.read_bytes()).hexdigest()
    model.with_name(model.name + ".sha256").write_text(f"{digest}  {model.name}\n")


def test_cli_overwrite_replaces_the_file_a_linked_out_points_to(runs, tmp_path, shared_data):
    target = tmp_path / "disk" / "r.csv"
    target.parent.mkdir()
    target.write_text("an earlier table\n")
    link = tmp_path / "here" / "r.csv"
    link.parent.mkdir()
    link.symlink_to(target)
    args = ("responsibility", "--model", str(runs / "mlp"), "--source", "av2")
    args += ("--path", str(shared_data / "av2" / "motion_forecasting"), "--out", str(link))
    refused = cli(*args)
    assert refused.returncode == 1 and "--overwrite" in refused.stderr
    assert target.read_text() == "an earlier table\n"
    done = cli(*args, "--overwrite")
    assert done.returncode == 0, done.stderr
    with target.open() as handle:
        assert next(csv.reader(handle)) == EXPECTED_COLUMNS
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert [p.name for p in link.parent.iterdir()] == ["r.csv"]  # no temporary, no lock
    assert [p.name for p in target.parent.iterdir()] == ["r.csv"]


def test_cli_refuses_a_model_file_that_is_not_tensors(runs, tmp_path):
    import shutil

    shutil.copytree(runs / "mlp", tmp_path / "run")
    torch.save({"net": torch.nn.Linear(2, 2)}, tmp_path / "run" / "model.pt")
    record_checksum(tmp_path / "run" / "model.pt")  # a well-formed file, just not tensors
    done = cli(
        "responsibility",
        "--model",
        str(tmp_path / "run"),
        "--source",
        "csv",
        "--path",
        str(tmp_path),
        "--out",
        str(tmp_path / "r.csv"),
    )
    assert done.returncode == 1 and "refused" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "r.csv").exists()


def test_t_is_the_recording_time_of_the_step(runs, tmp_path):
    """A window cut from a longer log: t = seconds since the recording's first timestamp."""
    from dataclasses import replace

    scene = traffic_scene(10, agents=3, steps=6)
    stamps = 42.0 + 0.1 * np.arange(6)  # the window starts 42 s into the recording
    scene = replace(scene, timestamps=stamps)
    rows = pairs(scene)
    write_csv(
        [annotate(SceneGamma(load_gamma_model(runs / "mlp")), scene, rows)], tmp_path / "w.csv"
    )
    with (tmp_path / "w.csv").open() as handle:
        read = list(csv.DictReader(handle))
    assert [int(r["step"]) for r in read] == rows[:, 2].tolist()
    assert [float(r["t"]) for r in read] == [float(stamps[k]) for k in rows[:, 2]]
    assert min(float(r["t"]) for r in read) >= 42.0


def test_a_model_with_non_finite_weights_is_refused(runs, tmp_path):
    import shutil

    from racbf.errors import RacbfError

    shutil.copytree(runs / "mlp", tmp_path / "run")
    state = torch.load(tmp_path / "run" / "model.pt", weights_only=True)
    state["head.0.bias"][5] = float("nan")
    torch.save(state, tmp_path / "run" / "model.pt")
    record_checksum(tmp_path / "run" / "model.pt")  # an intact file of non-finite weights
    with pytest.raises(RacbfError) as err:
        SceneGamma(load_gamma_model(tmp_path / "run"))
    assert str(err.value) == (
        f"{tmp_path / 'run' / 'model.pt'}: model has non-finite weights (nan) in head.0.bias"
    )


def test_cli_all_types_annotates_pedestrian_pairs_with_their_types(runs, tmp_path, shared_data):
    log = shared_data / "scenarionet" / "nuscenes" / "sd_nuscenes_scene-0757.pkl"
    base = ("responsibility", "--model", str(runs / "mlp"), "--source", "scenarionet")
    base += ("--path", str(log), "--theta-max", "180")
    every = cli(*base, "--all-types", "--out", str(tmp_path / "all.csv"))
    vehicles = cli(*base, "--out", str(tmp_path / "vehicles.csv"))
    assert every.returncode == 0 and vehicles.returncode == 0, every.stderr + vehicles.stderr
    from racbf.data import load_scenes

    scenes = {s.scene_id: s for s in load_scenes("scenarionet", str(log))}

    def read(name):
        with (tmp_path / name).open() as handle:
            return [dict(zip(CSV_COLUMNS, r, strict=True)) for r in list(csv.reader(handle))[1:]]

    every_rows, vehicle_rows = read("all.csv"), read("vehicles.csv")
    assert len(every_rows) == sum(
        len(pairs(s, theta_max_deg=180.0, vehicles_only=False)) for s in scenes.values()
    )
    found = set()
    for record in every_rows:
        scene = scenes[record["scene_id"]]
        ids = list(scene.agent_ids)
        for k in ("i", "j"):
            expected = scene.agent_types[ids.index(record[f"agent_{k}"])]
            assert record[f"type_{k}"] == expected
        found.add(tuple(sorted((record["type_i"], record["type_j"]))))
    assert ("pedestrian", "vehicle") in found and ("pedestrian", "pedestrian") in found
    assert {(r["type_i"], r["type_j"]) for r in vehicle_rows} == {("vehicle", "vehicle")}
    keyed = {(r["scene_id"], r["step"], r["agent_i"], r["agent_j"]): r for r in every_rows}
    for r in vehicle_rows:  # a vehicle pair is annotated the same either way
        assert keyed[(r["scene_id"], r["step"], r["agent_i"], r["agent_j"])] == r
