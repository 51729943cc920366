"""The per-crash figure (paper Fig. 2 layout)."""

from __future__ import annotations

import numpy as np
from PIL import Image

from racbf.forensics import analyze_crash, even_split, find_crashes, rss_verdict
from racbf.geometry import box_corners_np as box_outline
from racbf.viz.forensics_figure import forensics_figure, save_figure
from tests.forensics.scenes import ahead_gamma, rear_end


def test_four_panels_with_the_analysis_series(tmp_path):
    scene = rear_end()
    crash = find_crashes(scene)[0]
    analysis = analyze_crash(scene, crash, ahead_gamma)
    fig = forensics_figure(scene, analysis, rss_verdict(scene, crash))
    scene_ax, inputs_ax, gamma_ax, constraint_ax = fig.axes[:4]
    assert len(fig.axes) == 5  # + the yaw-rate twin axis
    # the trajectories end at the contact positions
    ends = {tuple(np.round(line.get_xydata()[-1], 6)) for line in scene_ax.lines[-2:]}
    assert ends == {tuple(np.round(scene.states[k, crash.step, :2], 6)) for k in (0, 1)}
    gammas = [line.get_ydata() for line in gamma_ax.lines]
    assert np.allclose(gammas[0], analysis.gamma[:, 0]) and np.allclose(
        gammas[1], analysis.gamma[:, 1]
    )
    values = [line.get_ydata() for line in constraint_ax.lines if len(line.get_ydata()) > 2]
    assert np.allclose(values[0], analysis.constraint[:, 0])
    assert np.allclose(inputs_ax.lines[1].get_ydata(), 2.0)  # the follower's acceleration
    assert "follower culpable" in fig._suptitle.get_text()
    path = save_figure(fig, tmp_path / "crash.png")
    with Image.open(path) as image:
        assert image.format == "PNG" and image.size[0] > 1000
    assert [p.name for p in tmp_path.iterdir()] == ["crash.png"]


def test_figure_without_history_or_rss():
    scene = rear_end()
    crash = find_crashes(scene)[0]
    analysis = analyze_crash(scene, crash, even_split)
    fig = forensics_figure(scene, analysis)
    assert "RSS" not in fig._suptitle.get_text()


def test_box_outline_is_a_rotated_rectangle():
    corners = box_outline(np.array([1.0, 2.0, 0.0, np.pi / 2]), np.array([4.0, 2.0]))
    assert np.allclose(corners, [[0.0, 4.0], [0.0, 0.0], [2.0, 0.0], [2.0, 4.0]])
