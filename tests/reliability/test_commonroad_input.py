"""Bad CommonRoad input: a file given directly fails with one RacbfError line naming it; in a
folder it is skipped with one warning line naming it; ``racbf data prepare`` writes nothing.

Every case is a hand-built scenario (:func:`tests.data.test_commonroad.scenario_xml`), edited.
"""

from __future__ import annotations

import logging
import math
import os
import re
import signal
import subprocess
import sys
import time
from importlib.util import find_spec
from itertools import pairwise
from pathlib import Path

import pytest

from racbf.data import load_scenes
from racbf.data.resample import MAX_STEPS
from racbf.data.sources.commonroad import MAX_FILE_MIB, GrowingReads
from racbf.errors import RacbfError
from tests.data.test_commonroad import (
    ROAD,
    lanelet,
    obstacle,
    scenario_xml,
    straight,
    write_xml,
)

pytestmark = pytest.mark.skipif(
    find_spec("commonroad") is None, reason="commonroad-io is not installed (extra [commonroad])"
)
GOOD = [straight(10), straight(11, x0=-15.0, y=3.5)]
CLI = [sys.executable, "-m", "racbf.cli"]


def good_text() -> str:
    return scenario_xml(GOOD)


def nan_position() -> str:
    rows = [(k, 1.0 * k, math.nan if k == 3 else 0.0, 0.0, 10.0) for k in range(20)]
    return scenario_xml([obstacle(10, "car", rows), GOOD[1]])


def degrees() -> str:
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    rows = [(k, c * k, s * k, 30.0, 10.0) for k in range(30)]  # heading 30° written as 30
    return scenario_xml([obstacle(10, "car", rows)])


def repeated_step() -> str:
    rows = [(min(k, 5), 1.0 * k, 0.0, 0.0, 10.0) for k in range(8)]
    return scenario_xml([obstacle(10, "car", rows)])


def unknown_successor() -> str:
    broken = lanelet(1, ROAD[0]["left"], ROAD[0]["right"], successors=[2, 99])
    return scenario_xml(GOOD, [broken, ROAD[1]])


def far_away() -> str:
    """Finite coordinates near the float limit: the fit would overflow them into inf."""
    rows = [(k, 1e307 + 0.0 * k, 1e308, 0.0, 10.0) for k in range(20)]
    return scenario_xml([obstacle(10, "car", rows), GOOD[1]])


def far_lanelet() -> str:
    far = lanelet(1, [(0, 2), (1e308, 2)], ROAD[0]["right"], successors=[2])
    return scenario_xml(GOOD, [far, ROAD[1]])


def late_step() -> str:
    """A time step of 2e9 (0.1 s: 6 years): dense arrays of 2e9 steps would take 89 GiB."""
    rows = [(0, 0.0, 0.0, 0.0, 10.0), (1, 1.0, 0.0, 0.0, 10.0), (2_000_000_000, 2.0, 0.0, 0.0, 1)]
    return scenario_xml([obstacle(10, "car", rows), GOOD[1]])


def no_vehicles() -> str:
    walker = obstacle(
        20, "pedestrian", [(k, 1.0, 0.1 * k, 1.57, 1.0) for k in range(9)], shape=("circle", 0.3)
    )
    return scenario_xml([walker])


# name -> (file text, what the one-line message must say)
CASES = {
    "truncated.xml": (good_text()[:2500], r"not a readable CommonRoad scenario \(ParseError"),
    "not_xml.xml": ("x,y\n1,2\n", r"not a readable CommonRoad scenario \(ParseError"),
    "old_version.xml": (
        good_text().replace('commonRoadVersion="2020a"', 'commonRoadVersion="2017a"'),
        "not a readable CommonRoad scenario .*2017a",
    ),
    "empty.xml": ("", "not a readable CommonRoad scenario"),
    "nan.xml": (nan_position(), "obstacle 10, time step 3: position or orientation not finite"),
    "degrees.xml": (degrees(), "headings disagree with the direction of motion"),
    "repeated.xml": (repeated_step(), "obstacle 10: repeated or negative time steps"),
    "bad_ref.xml": (unknown_successor(), "lanelet 1: successor refers to unknown lanelet 99"),
    "no_vehicles.xml": (no_vehicles(), r"no vehicles among its 1 dynamic obstacle\(s\)"),
    "no_obstacles.xml": (scenario_xml([]), "no dynamic obstacles"),
    "nan_dt.xml": (scenario_xml(GOOD, dt="nan"), r"timeStepSize nan: the time step must lie in"),
    "tiny_dt.xml": (scenario_xml(GOOD, dt="1e-300"), r"timeStepSize 1e-300: .* \[0.001, 10\] s"),
    "slow_dt.xml": (scenario_xml(GOOD, dt="3600"), r"timeStepSize 3600: .* \[0.001, 10\] s"),
    "late_step.xml": (late_step(), r"time steps 0 to 2000000000 of 0.1 s span 2e\+08 s, over"),
    "far.xml": (far_away(), r"agent 10, step 0: position \(1e\+307, 1e\+308\) m: .*±1e\+07 m"),
    "far_lanelet.xml": (far_lanelet(), r"lanelet 1: vertices must lie within ±1e\+07 m"),
    "huge_box.xml": (
        scenario_xml([straight(10, shape=("rectangle", 1e308, 1.8)), GOOD[1]]),
        r"agent 10: extent \(length 1e\+308, width 1.8\) m must lie in \(0, 100\] m",
    ),
    "wide_box.xml": (
        scenario_xml([straight(10, shape=("rectangle", 4.5, 120.0)), GOOD[1]]),
        r"agent 10: extent \(length 4.5, width 120\) m",
    ),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_bad_file_is_one_line_naming_it(tmp_path, name):
    text, match = CASES[name]
    file = write_xml(tmp_path / name, text)
    with pytest.raises(RacbfError, match=match) as err:
        load_scenes("commonroad", str(file))
    assert str(file) in str(err.value) and "\n" not in str(err.value)


def test_in_a_folder_bad_files_are_skipped_with_one_line_each(tmp_path, caplog):
    for name, (text, _) in CASES.items():
        write_xml(tmp_path / "sub" / name, text)
    write_xml(tmp_path / "good.xml", good_text())
    with caplog.at_level(logging.WARNING, logger="racbf.data.sources.commonroad"):
        scenes = load_scenes("commonroad", str(tmp_path))
    assert [s.scene_id for s in scenes] == ["ZAM_Test-1_1_T-1"]
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == len(CASES)
    for name, (_, match) in CASES.items():
        (line,) = [x for x in lines if str(tmp_path / "sub" / name) in x]
        assert "\n" not in line and line.endswith("(file skipped)")
        assert re.search(match, line), line


def test_a_folder_without_a_usable_scenario(tmp_path, caplog):
    with pytest.raises(RacbfError, match="no CommonRoad scenarios"):
        load_scenes("commonroad", str(tmp_path))
    write_xml(tmp_path / "a.xml", CASES["truncated.xml"][0])
    write_xml(tmp_path / "b.xml", CASES["nan.xml"][0])
    with pytest.raises(RacbfError, match=r"none of its 2 \.xml file\(s\) is a usable scenario"):
        load_scenes("commonroad", str(tmp_path))
    with pytest.raises(RacbfError, match="no such file or directory"):
        load_scenes("commonroad", str(tmp_path / "missing"))
    with pytest.raises(RacbfError, match="needs --path"):
        load_scenes("commonroad", None)


def test_prepare_writes_nothing_and_says_one_line(tmp_path):
    """``racbf data prepare`` as a user runs it (three commands at once: each starts torch)."""
    bad_file = write_xml(tmp_path / "one" / "truncated.xml", CASES["truncated.xml"][0])
    all_bad = tmp_path / "all_bad"
    for name in ("not_xml.xml", "bad_ref.xml", "nan.xml"):
        write_xml(all_bad / name, CASES[name][0])
    empty = tmp_path / "empty"
    empty.mkdir()
    runs = {}
    for path in (bad_file, all_bad, empty):
        out = tmp_path / f"out_{path.stem}"
        cmd = [*CLI, "data", "prepare", "--source", "commonroad", "--path", str(path)]
        proc = subprocess.Popen(
            [*cmd, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        runs[path] = (proc, out)
    for path, (proc, out) in runs.items():
        _, stderr = proc.communicate(timeout=300)
        lines = stderr.strip().splitlines()
        assert proc.returncode == 1, stderr
        assert not out.exists(), path
        assert lines[-1].startswith("racbf: error: ") and str(path) in lines[-1], stderr
        if path == all_bad:  # one line per skipped file, then the error
            assert len(lines) == 4, stderr
            for name in ("not_xml.xml", "bad_ref.xml", "nan.xml"):
                assert sum(str(all_bad / name) in line for line in lines[:-1]) == 1, stderr
        else:
            assert len(lines) == 1, stderr


def test_a_file_over_the_size_limit_is_refused_before_it_is_read(tmp_path):
    file = tmp_path / "huge.xml"
    with open(file, "wb") as handle:  # sparse: no disk space used
        handle.truncate(MAX_FILE_MIB * 2**20 + 1)
    with pytest.raises(RacbfError, match=f"over the {MAX_FILE_MIB} MiB limit") as err:
        load_scenes("commonroad", str(file))
    assert str(err.value).startswith(str(file)) and "\n" not in str(err.value)
    write_xml(tmp_path / "good.xml", good_text())  # in a folder: skipped, the rest is read
    assert [s.scene_id for s in load_scenes("commonroad", str(tmp_path))] == ["ZAM_Test-1_1_T-1"]


def with_comment(text: str, size: int) -> str:
    """``text`` with a comment of ``size`` bytes before its root element (one expat token)."""
    head, rest = text.split("\n", 1)
    return f"{head}\n<!--{'x' * size}-->\n{rest}"


def test_reads_grow_so_a_huge_token_is_parsed_in_linear_time(tmp_path):
    """expat re-scans a token cut by a read boundary from its start: with fixed 64 KiB reads a
    comment of n bytes costs n² / 64 KiB (bench/data.py times it); reads that double keep the
    re-scanned bytes below 2 n."""
    file = write_xml(tmp_path / "comment.xml", with_comment(good_text(), 8 << 20))
    sizes = []
    with GrowingReads(file) as reads:
        while data := reads.read(64 * 1024):
            sizes.append(len(data))
    assert sum(sizes) == file.stat().st_size
    assert sizes[:3] == [64 * 1024, 64 * 1024, 128 * 1024]
    assert all(b == 2 * a for a, b in pairwise(sizes[1:-1]))  # the last one: the rest
    assert len(sizes) <= 2 + math.ceil(math.log2(file.stat().st_size / (64 * 1024)))
    (scene,) = load_scenes("commonroad", str(file))  # the comment changes nothing
    (plain,) = load_scenes("commonroad", str(write_xml(tmp_path / "plain.xml", good_text())))
    assert scene.scene_id == plain.scene_id and (scene.states == plain.states).all()


def test_the_output_grid_is_bounded_before_resampling(tmp_path):
    """3 agents over 3600 s: 108 003 samples on the file's 0.1 s grid, 1.08e7 at dt = 1 ms."""
    rows = [(0, 0.0, 0.0, 0.0, 10.0), (36_000, 10.0, 0.0, 0.0, 0.0)]
    three = [straight(10), straight(11, x0=-15.0, y=3.5), obstacle(12, "car", rows)]
    file = write_xml(tmp_path / "long.xml", scenario_xml(three))
    cells = re.escape(f"3600001 time steps; a scene has at most {MAX_STEPS}")
    with pytest.raises(RacbfError, match=cells):
        load_scenes("commonroad", str(file), dt=0.001)
    for bad in (1e-4, 11.0):
        with pytest.raises(RacbfError, match="dt: expected a step in seconds"):
            load_scenes("commonroad", str(file), dt=bad)


def _reading(pid: int, file: Path) -> bool:
    """Whether process ``pid`` has ``file`` open."""
    try:
        links = [os.readlink(fd) for fd in Path(f"/proc/{pid}/fd").iterdir()]
    except OSError:
        return False
    return str(file.resolve()) in links


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")
@pytest.mark.parametrize(
    "sig, code, said",
    [(signal.SIGINT, 130, "interrupted (Ctrl-C)"), (signal.SIGTERM, 143, "terminated (SIGTERM)")],
)
def test_a_signal_during_the_xml_parse_stops_the_run(tmp_path, sig, code, said):
    """The signal is sent while ``racbf data prepare`` has the file open (reading and parsing
    it); a 60 MB comment took fixed 64 KiB reads minutes, and the signal waited for them."""
    file = write_xml(tmp_path / "big.xml", with_comment(good_text(), 60 << 20))
    out = tmp_path / "P"
    cmd = [
        *CLI,
        "data",
        "prepare",
        "--source",
        "commonroad",
        "--path",
        str(file),
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while proc.poll() is None and not _reading(proc.pid, file):
            time.sleep(0.002)
        assert proc.poll() is None, "the run ended before the signal"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == code, err
    assert len(lines) == 1 and f"racbf data prepare {said}" in lines[0], err
    assert not out.exists()  # only the resumable staging of the prepare stays beside it
    assert {p.name for p in tmp_path.iterdir()} <= {"big.xml", ".P.resume"}
