"""Prepared datasets on disk: round trip, atomic writes, corrupt directories."""

from __future__ import annotations

import hashlib
import json
import os
import zipfile

import numpy as np
import pytest

from racbf.data import Lane, Scene, SceneMap, load_prepared, pairs, save_prepared
from racbf.data.prepared import (
    input_fingerprint,
    load_prepared_pairs,
    read_summary,
    scene_arrays,
)
from racbf.errors import RacbfError


def scene(seed: int, with_map: bool = True) -> Scene:
    rng = np.random.default_rng(seed)
    a, t = 5, 12
    states = np.zeros((a, t, 4))
    states[..., :2] = rng.uniform(-20, 20, (a, t, 2))
    states[..., 2:] = rng.normal(size=(a, t, 2))
    scene_map = (
        SceneMap(
            drivable_areas=[rng.normal(size=(6, 2)), rng.normal(size=(4, 2))],
            lanes=[
                Lane(rng.normal(size=(5, 2)), rng.normal(size=(3, 2)), None, "l1"),
                Lane(rng.normal(size=(2, 2)), None, rng.normal(size=(4, 2)), "l2"),
            ],
            crossings=[rng.normal(size=(4, 2))],
        )
        if with_map
        else None
    )
    return Scene(
        scene_id=f"scene/{seed}",
        dt=0.1,
        timestamps=np.arange(t) * 0.1,
        agent_ids=["ego", "7", "8", "9", "10"],
        agent_types=["vehicle", "vehicle", "pedestrian", "vehicle", "other"],
        extents=rng.uniform(1, 5, (a, 2)),
        states=states,
        inputs=rng.normal(size=(a, t, 2)),
        valid=rng.random((a, t)) < 0.8,
        map=scene_map,
    )


def same(a: Scene, b: Scene) -> None:
    assert (a.scene_id, a.dt, a.agent_ids, a.agent_types) == (
        b.scene_id,
        b.dt,
        b.agent_ids,
        b.agent_types,
    )
    for name in ("timestamps", "extents", "states", "inputs", "valid"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (a.map is None) == (b.map is None)
    if a.map is not None:
        for x, y in zip(
            a.map.drivable_areas + a.map.crossings,
            b.map.drivable_areas + b.map.crossings,
            strict=True,
        ):
            assert np.array_equal(x, y)
        for x, y in zip(a.map.lanes, b.map.lanes, strict=True):
            assert x.lane_id == y.lane_id and np.array_equal(x.centerline, y.centerline)
            for side in ("left_boundary", "right_boundary"):
                u, v = getattr(x, side), getattr(y, side)
                assert (u is None and v is None) or np.array_equal(u, v)


def test_round_trip_and_summary(tmp_path):
    scenes = [scene(0), scene(1, with_map=False)]
    options = {"theta_max_deg": 60.0, "radius": 25.0}
    summary = save_prepared(scenes, tmp_path / "d", source="test", pairs_options=options)
    loaded = load_prepared(tmp_path / "d")
    for a, b in zip(scenes, loaded, strict=True):
        same(a, b)
    for s, p in zip(scenes, load_prepared_pairs(tmp_path / "d"), strict=True):
        assert np.array_equal(p, pairs(s, **options))
    on_disk = read_summary(tmp_path / "d")
    assert on_disk == summary and summary["source"] == "test"
    assert summary["scenes"] == 2 and summary["agents"] == 10 and summary["vehicles"] == 6
    assert summary["pairs"] == sum(len(pairs(s, **options)) for s in scenes)
    assert summary["seconds"] == pytest.approx(2 * 11 * 0.1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # no temporary leftovers


def test_scene_files_are_npz_with_fixed_dates(tmp_path):
    s = scene(3)
    save_prepared([s], tmp_path / "d", pairs_options={"radius": 25.0})
    file = tmp_path / "d" / "scenes" / "00000.npz"
    with zipfile.ZipFile(file) as archive:  # the bytes do not depend on the clock
        members = archive.infolist()
    assert {m.date_time for m in members} == {(1980, 1, 1, 0, 0, 0)}
    assert {m.compress_type for m in members} == {zipfile.ZIP_STORED}
    np.savez(tmp_path / "ref.npz", **scene_arrays(s, pairs(s, radius=25.0)))  # numpy's own
    with np.load(file) as ours, np.load(tmp_path / "ref.npz") as theirs:
        assert ours.files == theirs.files
        for name in theirs.files:
            assert ours[name].dtype == theirs[name].dtype, name
            assert np.array_equal(ours[name], theirs[name]), name
    save_prepared([s], tmp_path / "again", pairs_options={"radius": 25.0})
    assert (tmp_path / "again" / "scenes" / "00000.npz").read_bytes() == file.read_bytes()


def test_existing_directory_and_overwrite(tmp_path):
    save_prepared([scene(0)], tmp_path / "d")
    with pytest.raises(RacbfError, match="exists and is not empty"):
        save_prepared([scene(1)], tmp_path / "d")
    assert load_prepared(tmp_path / "d")[0].scene_id == "scene/0"
    save_prepared([scene(1), scene(2)], tmp_path / "d", overwrite=True)
    assert [s.scene_id for s in load_prepared(tmp_path / "d")] == ["scene/1", "scene/2"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_failed_run_leaves_nothing(tmp_path):
    def boom(s):
        if s.scene_id == "scene/1":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        save_prepared([scene(0), scene(1), scene(2)], tmp_path / "d", on_scene=boom)
    assert list(tmp_path.iterdir()) == []
    save_prepared([scene(0)], tmp_path / "d")
    with pytest.raises(KeyboardInterrupt):
        save_prepared([scene(0), scene(1)], tmp_path / "d", on_scene=boom, overwrite=True)
    assert load_prepared(tmp_path / "d")[0].scene_id == "scene/0"  # the old one is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def corrupt_npz(file, **changes):
    with np.load(file) as data:
        arrays = {k: data[k] for k in data.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(file, **arrays)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda d: (d / "summary.json").unlink(), r"summary.json: missing"),
        (lambda d: (d / "summary.json").write_text("{oops"), r"summary.json: not valid JSON"),
        (lambda d: (d / "summary.json").write_text('{"format": "x"}'), "not a racbf-prepared"),
        (lambda d: (d / "scenes" / "00000.npz").unlink(), r"00000.npz: missing scene file"),
        (
            lambda d: (d / "scenes" / "00000.npz").write_bytes(b"PK\x03\x04junk"),
            "corrupt scene file",
        ),
        (lambda d: (d / "scenes" / "00000.npz").write_bytes(b""), "corrupt scene file"),
        (
            lambda d: corrupt_npz(d / "scenes" / "00000.npz", states=None),
            r"missing array\(s\) states",
        ),
        (
            lambda d: corrupt_npz(d / "scenes" / "00000.npz", states=np.zeros((5, 3, 4))),
            "states has shape",
        ),
        (
            lambda d: corrupt_npz(d / "scenes" / "00000.npz", inputs=np.full((5, 12, 2), np.nan)),
            "inputs hold NaN",
        ),
        (
            lambda d: corrupt_npz(d / "scenes" / "00000.npz", pairs=np.array([[0, 9, 0]])),
            "out of range",
        ),
        (
            lambda d: corrupt_npz(d / "scenes" / "00000.npz", agent_types=np.array(["car"] * 5)),
            "unknown agent types",
        ),
    ],
)
def test_corrupt_directories_raise_one_line_errors(tmp_path, damage, message):
    save_prepared([scene(0)], tmp_path / "d")
    damage(tmp_path / "d")
    with pytest.raises(RacbfError, match=message) as err:
        load_prepared(tmp_path / "d")
    assert "\n" not in str(err.value) and str(tmp_path / "d") in str(err.value)


def test_not_a_directory(tmp_path):
    with pytest.raises(RacbfError, match="not a directory"):
        load_prepared(tmp_path / "nothing")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "summary.json").write_text(
        json.dumps({"format": "racbf-prepared", "version": 99})
    )
    with pytest.raises(RacbfError, match="format version 99"):
        load_prepared(tmp_path / "d")


def test_input_fingerprint_follows_contents_not_dates(tmp_path):
    folder = tmp_path / "input"
    (folder / "sub").mkdir(parents=True)
    (folder / "a.csv").write_bytes(b"1,2,3\n")
    (folder / "sub" / "b.csv").write_bytes(b"4,5,6\n")
    first = input_fingerprint(folder)
    expected = hashlib.sha256()
    for name, data in (("a.csv", b"1,2,3\n"), ("sub/b.csv", b"4,5,6\n")):
        content = hashlib.sha256(data).hexdigest()
        expected.update(f"{len(name)}:{name}:{len(data)}:{content};".encode())
    assert first == f"sha256:{expected.hexdigest()}"
    stat = (folder / "a.csv").stat()
    os.utime(folder / "a.csv", ns=(stat.st_atime_ns, stat.st_mtime_ns - 10**9))
    assert input_fingerprint(folder) == first  # a date alone is no change
    (folder / "a.csv").write_bytes(b"1,2,4\n")  # same size ...
    os.utime(folder / "a.csv", ns=(stat.st_atime_ns, stat.st_mtime_ns - 10**9))  # ... older
    assert input_fingerprint(folder) != first
    (folder / "a.csv").write_bytes(b"1,2,3\n")
    (folder / "sub" / "b.csv").rename(folder / "b.csv")  # a file moved is another input
    assert input_fingerprint(folder) != first
    single = f"0::6:{hashlib.sha256(b'1,2,3' + bytes([10])).hexdigest()};"
    assert (
        input_fingerprint(folder / "a.csv")
        == f"sha256:{hashlib.sha256(single.encode()).hexdigest()}"
    )
    assert input_fingerprint(None) is None
