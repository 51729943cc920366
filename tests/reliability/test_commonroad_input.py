"""Bad CommonRoad input: a file given directly fails with one RacbfError line naming it; in a
folder it is skipped with one warning line naming it; ``racbf data prepare`` writes nothing.

Every case is a hand-built scenario (:func:`tests.data.test_commonroad.scenario_xml`), edited.
"""

from __future__ import annotations

import logging
import math
import re
import subprocess
import sys
from importlib.util import find_spec

import pytest

from racbf.data import load_scenes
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
