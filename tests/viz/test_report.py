"""The demo report: Table 1 numbers and figures, checked in a real browser (headless Chromium)."""

import re
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from racbf.viz.report import ReportContent, report_markdown, table1_markdown, write_report

CLOSED_LOOP = {
    "scenarios": 12,
    "dt": 0.1,
    "horizon_s": 10,
    "methods": {
        m: {
            "validation_constraint_violation": v,
            "collision_rate": c,
            "starts_in_collision": 1,
            "ego_at_fault_collision_rate": c - 1 / 12 if c else 0.0,
            "other_at_fault_collision_rate": 1 / 12 if c else 0.0,
            "unclear_collision_rate": 0.0,
            "rss_ego_at_fault_collision_rate": 0.0,
            "rss_other_at_fault_collision_rate": 0.0,
            "rss_unclear_collision_rate": c,
            "off_road_fraction": 0.01,
            "distance_covered": d,
            "mean_slack": 0.0,
            "mean_intervention": 0.5,
        }
        for m, v, c, d in (
            ("none", None, 0.5, 120.0),
            ("worst_case", 0.4, 0.0, 80.0),
            ("even_split", 0.08, 1 / 12, 110.0),
            ("learned", 0.1, 0.0, 108.5),
        )
    },
    "judge": {"gamma": "learned γ of RUN", "window_s": 3.0, "rss": True, "rule": "the rule"},
}
FORENSICS = {
    "crashes": [
        {
            "scene": "merge-3",
            "agents": ["ego", "7"],
            "time": 4.2,
            "culpable": "ego",
            "margin": 0.8,
            "rss": {"responsible": "ego"},
            "reasoning": "ego violated its RA-CBF constraint most",
        }
    ]
}


def _content(tmp_path):
    (tmp_path / "figures").mkdir()
    red = np.zeros((60, 200, 3), np.uint8)
    red[..., 0] = 255
    Image.fromarray(red).save(tmp_path / "figures" / "red.png")
    return ReportContent(
        title="racbf demo",
        closed_loop=CLOSED_LOOP,
        forensics=FORENSICS,
        figures=[("a red test figure", "figures/red.png")],
        steps=[("train", 12.5, "3 epochs")],
        config={"seed": 0},
    )


def test_table1_markdown_has_ours_beside_the_papers():
    md = table1_markdown(CLOSED_LOOP)
    assert "8.00 % (paper 8.13 %)" in md  # even split validation violation
    assert "8.33 % (paper 2.50 %)" in md  # even split collision rate 1/12
    assert "108.50 (paper 307.84)" in md


def _row(md: str, title: str) -> list[str]:
    line = next(x for x in md.splitlines() if x.startswith(f"| {title} |"))
    return [c.strip() for c in line.strip("|").split("|")][1:]


def test_table1_shows_collisions_by_fault_and_the_judge(tmp_path):
    md = table1_markdown(CLOSED_LOOP)
    # columns: none, worst case, even split, learned; none: 6/12 = 5/12 ego + 1/12 other
    assert _row(md, "Collisions, ego at fault (RA-CBF)") == [
        "41.67 %",
        "0.00 %",
        "0.00 %",
        "0.00 %",
    ]
    assert _row(md, "Collisions, other at fault (RA-CBF)")[0] == "8.33 %"
    assert _row(md, "Collisions, fault unclear (RSS)") == ["50.00 %", "0.00 %", "8.33 %", "0.00 %"]
    assert "learned γ of RUN" in md and "the rule" in md
    report = report_markdown(_content(tmp_path))
    assert "Collisions, other at fault (RSS)" in report and "learned γ of RUN" in report
    old = {**CLOSED_LOOP, "methods": {"none": {"collision_rate": 0.5}}}
    del old["judge"]
    assert _row(table1_markdown(old), "Collisions, ego at fault (RA-CBF)") == ["–"]


def test_scenarios_starting_in_collision_get_their_own_row(tmp_path):
    title = "Scenarios starting in collision (out of the collision rates)"
    assert _row(table1_markdown(CLOSED_LOOP), title) == ["1", "1", "1", "1"]
    assert f"| {title} | 1 |" in report_markdown(_content(tmp_path))


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    pytest.skip("Chromium is not installed (Debian package 'chromium')")


_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]


def test_report_renders_in_a_real_browser(tmp_path):
    browser = _chromium()
    write_report(_content(tmp_path), tmp_path)
    page = (tmp_path / "report.html").as_uri()
    profile = tmp_path / "profile"
    dom = subprocess.run(
        [browser, *_FLAGS, f"--user-data-dir={profile}", "--dump-dom", page],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    ).stdout
    assert dom.count("<table") == 3
    cells = re.findall(r"<td>(.*?)</td>", dom)
    assert "8.00 % (paper 8.13 %)" in cells and "ego" in cells
    shot = tmp_path / "shot.png"
    subprocess.run(
        [
            browser,
            *_FLAGS,
            f"--user-data-dir={profile}",
            f"--screenshot={shot}",
            "--window-size=1200,3000",
            page,
        ],
        capture_output=True,
        timeout=120,
        check=False,
    )
    pixels = np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3).astype(int)
    pure_red = (pixels[:, 0] > 240) & (pixels[:, 1] < 20) & (pixels[:, 2] < 20)
    assert pure_red.sum() > 5000  # the figure was loaded and drawn, not a broken-image icon
