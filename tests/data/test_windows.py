"""Windows of long recordings: ids, clock, coverage, and the load_scenes options."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.data.scene import Scene
from racbf.data.windows import cut_windows, recording_id, window_starts
from racbf.errors import RacbfError


def recording(seconds: float, dt: float = 0.1) -> Scene:
    t = round(seconds / dt) + 1
    stamps = np.arange(t) * dt
    states = np.zeros((2, t, 4))
    states[:, :, 0] = stamps * 10.0  # x = 10 m/s · t: a window's states tell its clock
    states[1, :, 1] = 5.0
    valid = np.ones((2, t), dtype=bool)
    valid[1, t // 2 - 10 :] = False  # agent "b" leaves before the last window starts
    return Scene(
        "rec",
        dt,
        stamps,
        ["a", "b"],
        ["vehicle", "vehicle"],
        np.full((2, 2), 2.0),
        states,
        np.zeros((2, t, 2)),
        valid,
        ego_id="a",
    )


def test_a_short_recording_stays_whole():
    scene = recording(9.0)
    assert cut_windows(scene) == [scene]
    assert window_starts(101, 0.1, 10.0, 5.0) == [0]  # exactly 10 s: whole


def test_windows_cover_the_recording_and_keep_its_clock():
    scene = recording(19.9)
    windows = cut_windows(scene, 10.0, 5.0)
    assert [w.scene_id for w in windows] == ["rec@0", "rec@5", "rec@9.9"]
    for w in windows:
        assert w.num_steps == 101 and recording_id(w.scene_id) == "rec"
        np.testing.assert_allclose(w.states[0, :, 0], 10.0 * w.timestamps)  # same clock
        assert w.ego_id == "a"
    covered = np.concatenate([np.round(w.timestamps / 0.1) for w in windows])
    assert set(covered.astype(int)) == set(range(200))
    assert windows[-1].timestamps[-1] == pytest.approx(19.9)
    # "b" is valid only in the first half: gone from the last window
    assert windows[0].agent_ids == ["a", "b"] and windows[-1].agent_ids == ["a"]


def test_window_zero_keeps_whole_and_bad_options_are_refused():
    scene = recording(30.0)
    assert cut_windows(scene, 0.0, 5.0) == [scene]
    assert len(cut_windows(scene, 10.0, 10.0)) == 3  # 0, 10, 20
    with pytest.raises(ValueError):
        cut_windows(scene, 10.0, 0.0)


def test_load_scenes_windows_every_source_the_same_way(tmp_path):
    from racbf.data import load_scenes

    with pytest.raises(RacbfError, match="window_s"):
        load_scenes("sim", None, num_scenes=1, duration_s=1.0, window_s=-1)
    with pytest.raises(RacbfError, match="stride_s"):
        load_scenes("sim", None, num_scenes=1, duration_s=1.0, stride_s=0)
    whole = load_scenes("sim", None, num_scenes=1, duration_s=3.0, window_s=0)
    cut = load_scenes("sim", None, num_scenes=1, duration_s=3.0, window_s=2.0, stride_s=1.0)
    assert [s.scene_id.split("@")[1] for s in cut] == ["0", "1"]
    np.testing.assert_array_equal(cut[1].timestamps, whole[0].timestamps[10:31])
    agent = whole[0].agent_ids.index(cut[1].agent_ids[0])
    np.testing.assert_array_equal(cut[1].states[0], whole[0].states[agent, 10:31])
