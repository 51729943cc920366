"""Data preparation never imports torch (a Ray worker that prepares data starts without it):
:mod:`racbf.geometry` imports torch only inside its torch functions. Each check runs in a fresh
interpreter, since this one has imported torch long ago."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
# every data source that reads recorded traffic; ``sim`` runs torch policies, so it may import it
RECORDED_SOURCES = ("av2", "nuscenes", "csv", "scenarionet", "commonroad")


def run_fresh(code: str) -> dict:
    """Run ``code`` in a new interpreter; it prints a JSON object as its last line."""
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_importing_prepare_and_every_recorded_source_does_not_import_torch():
    code = f"""
import importlib, json, sys
import racbf.pipelines.prepare, racbf.data.parallel, racbf.data.prepared, racbf.data.pairs
from racbf.data.loader import RECORDINGS, SOURCES
names = {RECORDED_SOURCES!r}
for name in names:
    for target in (SOURCES[name], RECORDINGS.get(name, SOURCES[name])):
        importlib.import_module(target.split(":")[0])
print(json.dumps({{"torch": "torch" in sys.modules, "sources": sorted(set(names) & set(SOURCES))}}))
"""
    out = run_fresh(code)
    assert out["sources"] == sorted(RECORDED_SOURCES)
    assert out["torch"] is False


def test_preparing_real_recordings_does_not_import_torch():
    """Load, fit, window, pair and serialise a shared file of three sources, as a worker does."""
    files = {
        "av2": SHARED / "av2" / "motion_forecasting",
        "commonroad": SHARED / "commonroad" / "DEU_AachenBendplatz",
        "scenarionet": SHARED / "scenarionet" / "waymo" / "sd_waymo_7b24d74b506c94ce.pkl",
    }
    missing = [str(p) for p in files.values() if not p.exists()]
    if missing:
        pytest.skip(f"shared data not found: {', '.join(missing)}")
    code = f"""
import json, sys
from racbf.pipelines.prepare import RecordingJob, prepare_recording
from racbf.data.fitting import FitConfig
from racbf.data.loader import SOURCES
scenes = {{}}
for source, path in { ({k: str(v) for k, v in files.items()})!r}.items():
    job = RecordingJob(source, SOURCES[source], path, {{"fit": FitConfig()}},
                       {{"radius": 30.0}}, False)
    result = prepare_recording(job)
    assert result.error is None and result.skipped is None, result
    scenes[source] = len(result.scenes)
print(json.dumps({{"torch": "torch" in sys.modules, "scenes": scenes}}))
"""
    out = run_fresh(code)
    assert all(n >= 1 for n in out["scenes"].values()), out
    assert out["torch"] is False


def test_the_torch_functions_still_work_after_a_torch_free_import():
    """``racbf.geometry`` imported first without torch: its torch functions import it when
    called, and agree with the numpy corner formula."""
    code = """
import json, sys
import numpy as np
from racbf.geometry import box_corners, box_corners_np, box_signed_distance, wrap_angle
before = "torch" in sys.modules
state = np.array([1.0, 2.0, 0.0, 0.3])
import torch
corners = box_corners(torch.tensor([1.0, 2.0]), torch.tensor(0.3), torch.tensor([4.0, 2.0]))
apart = box_signed_distance(
    torch.tensor([0.0, 0.0]), torch.tensor(0.0), torch.tensor([4.0, 2.0]),
    torch.tensor([10.0, 0.0]), torch.tensor(0.0), torch.tensor([4.0, 2.0]),
)
print(json.dumps({
    "before": before,
    "corners": corners.tolist(),
    "corners_np": box_corners_np(state, np.array([4.0, 2.0])).tolist(),
    "sd": float(apart),
    "wrap": float(wrap_angle(torch.tensor(3 * np.pi / 2))),
}))
"""
    out = run_fresh(code)
    assert out["before"] is False
    np.testing.assert_allclose(out["corners"], out["corners_np"], atol=1e-6)
    assert out["sd"] == pytest.approx(6.0)  # centres 10 m apart, half-lengths 2 + 2
    assert out["wrap"] == pytest.approx(-np.pi / 2)
