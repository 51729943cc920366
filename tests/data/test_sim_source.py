"""The ``sim`` data source: valid scenes whose fitted speeds match highway-env's own."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.data import load_scenes
from racbf.data.scene import AGENT_TYPES
from racbf.errors import RacbfError
from racbf.sim.scenarios import KINDS, make_scenario_set
from racbf.sim.source import load_sim_scenes, recording


@pytest.fixture(scope="module")
def scenes():
    return load_sim_scenes(num_scenes=4, duration_s=4.0, seed=3)


def test_scenes_are_valid_demonstrations(scenes):
    assert [s.scene_id.split("-")[1] for s in scenes] == list(KINDS)
    for s in scenes:
        assert s.dt == pytest.approx(0.1) and s.num_steps == 41
        np.testing.assert_allclose(s.timestamps, np.arange(41) * 0.1)
        assert "ego" in s.agent_ids and len(set(s.agent_ids)) == s.num_agents > 3
        assert s.valid[s.agent_ids.index("ego")].all()
        assert set(s.agent_types) <= set(AGENT_TYPES)
        assert np.all(s.extents > 0)
        assert np.isfinite(s.states[s.valid]).all() and np.isfinite(s.inputs[s.valid]).all()
        assert s.map is not None and s.map.drivable_areas and s.map.lanes
        for lane in s.map.lanes:
            assert lane.centerline.shape[1] == 2 and lane.left_boundary is not None
        assert int(s.scene_id.rsplit("-", 1)[1]) % 2 == 1  # never an evaluation seed


def test_fitted_speed_matches_highway_env_speed(scenes):
    specs = make_scenario_set(4, 3, duration_s=4.0, purpose="demonstration")
    errors = []
    for scene, spec in zip(scenes, specs, strict=True):
        raw = recording(spec)  # highway-env run again: its own vehicle.speed every step
        assert raw.agent_ids == scene.agent_ids
        both = raw.valid & scene.valid
        errors.append(np.abs(scene.states[..., 2] - raw.states[..., 2])[both])
        # the recorded positions move by |v| dt per step (highway-env's Euler step)
        step = np.linalg.norm(np.diff(raw.states[..., :2], axis=1), axis=-1)
        pair = raw.valid[:, 1:] & raw.valid[:, :-1]
        moved = np.abs(step - np.abs(raw.states[:, :-1, 2]) * 0.1)[pair]
        assert np.median(moved) < 1e-6
    errors = np.concatenate(errors)
    assert np.median(errors) < 0.1
    assert np.percentile(errors, 90) < 0.5


def test_yaml_options(tmp_path):
    good = tmp_path / "sim.yaml"
    good.write_text("kinds: [merge]\nnum_scenes: 1\nduration_s: 2.0\nseed: 5\n")
    (scene,) = load_scenes("sim", str(good))
    assert scene.scene_id.startswith("sim-merge-") and scene.num_steps == 21
    cases = {
        "speed: 3\n": "unknown key 'speed'",
        "- 1\n- 2\n": "mapping",
        "num_scenes: two\n": "num_scenes",
        "num_scenes: 0\n": "num_scenes",
        "kinds: [parking]\n": "parking",
        "duration_s: -1\n": "duration_s",
        "seed: 1.5\n": "seed",
        "kinds: [merge\n": "not a readable YAML file",
        "num_scenes: 1\nnum_scenes: 2\n": "duplicate key",
        "density: .inf\n": "finite",
    }
    for text, message in cases.items():
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(RacbfError, match=message) as err:
            load_sim_scenes(bad)
        assert str(bad) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(RacbfError, match="not found"):
        load_sim_scenes(tmp_path / "missing.yaml")
