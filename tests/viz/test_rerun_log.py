"""Rerun recordings of the closed loop (racbf.viz.rerun_log), read back with rerun's reader."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader

from racbf.pipelines.evaluate import EvaluationConfig, evaluate, write_recording
from racbf.sim.scenarios import make_scenario_set
from racbf.viz.rerun_log import entity, gamma_colors

METHODS = ("none", "even_split")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two 10 s simulated scenarios under two methods (as `racbf evaluate --source sim
    --scenarios 2 --methods none,even_split --gifs 0 --record run.rrd` runs them), and the
    recording's chunks by entity path."""
    specs = make_scenario_set(2, 0)
    result = evaluate(specs, None, EvaluationConfig(methods=METHODS, gifs=0), progress=False)
    path = tmp_path_factory.mktemp("record") / "run.rrd"
    write_recording(result, path)
    chunks: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        chunks.setdefault(chunk.entity_path, []).append(chunk)
    return result, chunks


def column(chunks, name: str) -> list:
    """The values of column ``name`` over ``chunks``, in step order."""
    rows = []
    for chunk in chunks:
        batch = chunk.to_record_batch().to_pydict()
        rows += list(zip(batch["step"], batch[name], strict=True))
    return [v for _, v in sorted(rows, key=lambda r: r[0])]


def test_every_scenario_and_method_has_its_map_boxes_inputs_pairs_and_events(recorded):
    result, chunks = recorded
    for method in METHODS:
        for r in result.results[method]:
            root = entity(r.scenario_id, method)
            assert all(c.is_static for c in chunks[f"{root}/map/lanes"])
            assert f"{root}/map/edges" in chunks
            ego = chunks[f"{root}/agents/ego"]
            assert {"step", "time"} <= set(ego[0].timeline_names)
            assert sum(c.num_rows for c in ego) == len(r.ego_states) >= 90
            scalars = [
                p
                for p in chunks
                if p.startswith(root)
                and "Scalars:scalars" in chunks[p][0].to_record_batch().schema.names
            ]
            assert len(scalars) >= 3
            for series in ("u/a", "u/omega", "u_des/a", "u_des/omega", "slack"):
                rows = sum(c.num_rows for c in chunks[f"{root}/ego/{series}"])
                assert rows == len(r.ego_inputs) >= 90
            seen = {i for ids in r.neighbour_ids for i in ids}
            assert seen and all(f"{root}/pairs/{i}/h" in chunks for i in seen)
            assert all(f"{root}/pairs/{i}/constraint" in chunks for i in seen)
            for agent in seen:  # every observed agent moves in the recording
                assert f"{root}/agents/{agent}" in chunks
    collided = [(m, r) for m in METHODS for r in result.results[m] if r.collided]
    assert collided, "the two scenarios are expected to hold a collision (none method)"
    method, r = collided[0]
    texts = column(chunks[f"{entity(r.scenario_id, method)}/events"], "TextLog:text")
    assert any(t[0].startswith(f"collision: ego × {r.collision_with}") for t in texts)
    assert any("verdict" in t[0] and "margin" in t[0] and "RSS" in t[0] for t in texts)


def test_the_recorded_input_at_step_10_is_the_rollouts(recorded):
    result, chunks = recorded
    r = result.results["even_split"][0]
    root = entity(r.scenario_id, "even_split")
    for c, part in enumerate(("a", "omega")):
        u = column(chunks[f"{root}/ego/u/{part}"], "Scalars:scalars")
        u_des = column(chunks[f"{root}/ego/u_des/{part}"], "Scalars:scalars")
        assert u[10][0] == pytest.approx(r.ego_inputs[10, c], abs=1e-12)
        assert u_des[10][0] == pytest.approx(r.desired_inputs[10, c], abs=1e-12)
    unfiltered = result.results["none"][0]  # no filter: u = u_des at every step
    root = entity(unfiltered.scenario_id, "none")
    u = np.array(column(chunks[f"{root}/ego/u/a"], "Scalars:scalars"))
    u_des = np.array(column(chunks[f"{root}/ego/u_des/a"], "Scalars:scalars"))
    np.testing.assert_allclose(u, u_des)


def test_the_even_split_filter_keeps_every_recorded_constraint_without_slack(recorded):
    """Where the even-split QP needed no slack, the RA-CBF constraint (γ ≡ 0) of every
    neighbour, recomputed from the recorded states, holds: an independent check of C."""
    result, chunks = recorded
    for r in result.results["even_split"]:
        root = entity(r.scenario_id, "even_split")
        free = set(np.flatnonzero(r.slack <= 1e-9))
        for agent in {i for ids in r.neighbour_ids for i in ids}:
            rows = []
            for chunk in chunks[f"{root}/pairs/{agent}/constraint"]:
                batch = chunk.to_record_batch().to_pydict()
                rows += zip(batch["step"], batch["Scalars:scalars"], strict=True)
            held = [v[0] for k, v in rows if k in free]
            assert min(held, default=0.0) >= -1e-4, agent


def test_gamma_colours_run_from_blue_through_white_to_red():
    colors = gamma_colors(np.array([-2.0, -0.5, 0.0, 0.5, 2.0]))
    np.testing.assert_array_equal(colors[2], [255, 255, 255, 255])
    np.testing.assert_array_equal(colors[0], [0, 0, 255, 255])
    np.testing.assert_array_equal(colors[4], [255, 0, 0, 255])
    assert colors[1, 0] == colors[1, 1] == 127 and colors[3, 2] == 127


def run_cli(monkeypatch, *args: str) -> int:
    from racbf.cli import main

    monkeypatch.setattr(sys, "argv", ["racbf", *args])
    with pytest.raises(SystemExit) as exit_info:
        main()
        raise SystemExit(0)
    return int(exit_info.value.code or 0)


def test_an_existing_record_file_is_refused_without_overwrite(monkeypatch, tmp_path, capsys):
    record = tmp_path / "run.rrd"
    record.write_bytes(b"kept")
    code = run_cli(
        monkeypatch, "evaluate", "--scenarios", "1", "--methods", "none", "--out", str(tmp_path / "E"),
        "--record", str(record),
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 1 and "--record" in err and "exists" in err and len(err.splitlines()) == 1
    assert record.read_bytes() == b"kept" and not (tmp_path / "E").exists()


def test_a_record_file_inside_out_or_not_rrd_is_refused(monkeypatch, tmp_path, capsys):
    for record in (tmp_path / "E" / "run.rrd", tmp_path / "run.txt"):
        code = run_cli(
            monkeypatch, "evaluate", "--scenarios", "1", "--methods", "none", "--out", str(tmp_path / "E"),
            "--record", str(record),
        )  # fmt: skip
        err = capsys.readouterr().err
        assert code == 1 and str(record) in err and len(err.splitlines()) == 1
        assert not (tmp_path / "E").exists()


def test_view_says_in_one_line_what_is_wrong(monkeypatch, tmp_path, capsys):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    for path, words in ((bad, "not a Rerun recording"), (tmp_path / "none.rrd", "not exist")):
        assert run_cli(monkeypatch, "view", str(path)) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0] and str(path) in err[0]


def test_view_without_a_display_says_so(monkeypatch, recorded, tmp_path, capsys):
    result, _ = recorded
    path = tmp_path / "one.rrd"
    write_recording(result, path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is Linux's")
    assert run_cli(monkeypatch, "view", str(path)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no display" in err[0]
    assert os.path.getsize(path) > 0


def test_a_forensics_recording_holds_each_crashs_gamma_and_constraint(monkeypatch, tmp_path):
    """`racbf forensics --record`: the crash's window traces equal forensics.json's."""
    from tests.forensics.scenes import rear_end, write_interaction_csv

    log = tmp_path / "vehicle_tracks_000.csv"
    write_interaction_csv(rear_end(), log)
    record = tmp_path / "crash.rrd"
    code = run_cli(
        monkeypatch, "forensics", "--model", "even-split", "--source", "csv", "--path", str(log),
        "--out", str(tmp_path / "F"), "--no-progress", "--record", str(record),
    )  # fmt: skip
    assert code == 0
    found = json.loads((tmp_path / "F" / "forensics.json").read_text())
    crash = found["crashes"][0]
    chunks: dict[str, list] = {}
    for chunk in RrdReader(record).stream():
        chunks.setdefault(chunk.entity_path, []).append(chunk)
    scene_root = entity("forensics", crash["scene"])
    assert not any("/map/" in p for p in chunks)  # a CSV log has no map
    assert all(f"{scene_root}/agents/{a}" in chunks for a in crash["agents"])
    root = entity("forensics", crash["scene"], "crash_000")
    h = column(chunks[f"{root}/h"], "Scalars:scalars")
    np.testing.assert_allclose([v[0] for v in h], crash["series"]["h"])
    for agent in crash["agents"]:
        for key in ("gamma", "constraint"):
            values = column(chunks[f"{root}/{agent}/{key}"], "Scalars:scalars")
            np.testing.assert_allclose([v[0] for v in values], crash[key][agent])
    texts = column(chunks[f"{root}/events"], "TextLog:text")
    assert f"culpable {crash['culpable']}" in texts[0][0] and "margin" in texts[0][0]


def test_record_without_rerun_installed_fails_before_the_run(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` raises ImportError
    code = run_cli(
        monkeypatch, "evaluate", "--scenarios", "1", "--methods", "none", "--out",
        str(tmp_path / "E"), "--record", str(tmp_path / "run.rrd"),
    )  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "pip install 'racbf[viewer]'" in err[0]
    assert not (tmp_path / "E").exists() and not (tmp_path / "run.rrd").exists()


def test_ids_with_slashes_spaces_and_at_signs_stay_one_entity_part(tmp_path):
    from dataclasses import replace

    from racbf.viz.rerun_log import log_forensics, recording
    from tests.forensics.scenes import rear_end

    scene = rear_end()
    scene = replace(scene, scene_id="log/a b@5.0", agent_ids=["lead car", "follower/1"])
    path = tmp_path / "ids.rrd"
    with recording(path) as stream:
        log_forensics(stream, [scene], {"crashes": []})
    paths = {chunk.entity_path for chunk in RrdReader(path).stream()}
    agents = {p for p in paths if "/agents/" in p}
    assert agents == {
        entity("forensics", "log/a b@5.0", "agents", a) for a in ("lead car", "follower/1")
    }
    assert all(p.count("/") - p.count("\\/") == 4 for p in agents)


def test_the_demo_recording_holds_the_closed_loop_and_the_forensics(recorded, tmp_path):
    from racbf.forensics import even_split
    from racbf.pipelines.demo import DemoConfig, _crashed, _record
    from racbf.pipelines.forensics import ForensicsConfig, analyze_scenes

    result, _ = recorded
    config = DemoConfig.quick()
    crashed = _crashed(config, result.results)
    found = analyze_scenes(crashed, even_split, ForensicsConfig(with_rss=False), progress=False)
    path = tmp_path / "demo.rrd"
    _record(path, config, result, found)
    paths = {chunk.entity_path for chunk in RrdReader(path).stream()}
    for method in METHODS:
        assert entity(result.results[method][0].scenario_id, method, "ego", "u", "a") in paths
    assert found["crashes"]
    crash = found["crashes"][0]
    root = entity("forensics", crash["scene"], "crash_000")
    assert {f"{root}/h", f"{root}/events"} <= paths
