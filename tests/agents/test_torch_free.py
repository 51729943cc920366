"""The exported filter without PyTorch: ``racbf.SafetyFilter.load(export)`` runs in a process
where ``import torch`` fails, and matches the torch model of the same trained run.

A tiny state-only γ is trained here by the project's own training code (:func:`racbf.learn.
train.fit`) on simulated two-lane traffic and exported (:func:`racbf.pipelines.export.
export_model`). On scenes held out of training, the child process (torch blocked) computes γ
of ≥ 1,000 pair samples and filters ≥ 100 ego steps (its neighbours, the road rows of the
scene's map, kink and chord rows) with onnxruntime alone; the parent computes the same with
:class:`racbf.learn.torch_gamma.TorchGammaModel` through the same filter.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import racbf
from racbf.data import pairs
from racbf.learn.config import TrainConfig
from racbf.learn.features import pair_features
from racbf.learn.model import ModelConfig
from tests.agents.held_out import HELD_OUT_SEEDS, STEPS, step_inputs
from tests.learn.scenes import traffic_scene

torch = pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[2]
TRAIN_SEEDS = range(4)  # the held-out scenes (tests/agents/held_out.py) are never trained on
#: every step of a few scenes; epochs enough for γ to move away from its initial values
CONFIG = TrainConfig(model=ModelConfig(encoder="none"), epochs=3, steps_per_batch=4, step_stride=1)
#: blocks every import of torch (and its submodules) in the child process
NO_TORCH = textwrap.dedent(
    """
    import importlib.abc, sys

    class NoTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ModuleNotFoundError(f"{name} is blocked in this test", name=name)
            return None

    sys.meta_path.insert(0, NoTorch())
    """
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(run folder, export folder) of a γ trained and exported by the project's code."""
    from racbf.learn.train import fit
    from racbf.pipelines.export import export_model

    root = tmp_path_factory.mktemp("torch_free")
    scenes = [traffic_scene(seed, agents=5, steps=30) for seed in TRAIN_SEEDS]
    fit(scenes, [pairs(s) for s in scenes], root / "run", CONFIG, progress=False)
    export_model(root / "run", root / "export")
    return root / "run", root / "export"


def held_out_features(config: ModelConfig, count: int = 1200):
    """Features ``[P, F]`` (P ≥ ``count``) of the pairs of held-out scenes, seen from i, j."""
    parts_i, parts_j, total = [], [], 0
    for seed in HELD_OUT_SEEDS:
        scene = traffic_scene(seed, agents=6, steps=40)
        rows = pairs(scene)
        f_i, f_j = pair_features(scene, rows[:, 0], rows[:, 1], rows[:, 2], config)
        parts_i.append(f_i)
        parts_j.append(f_j)
        total += len(rows)
        if total >= count:
            break
    return np.concatenate(parts_i), np.concatenate(parts_j)


CHILD = """
import json, sys
import numpy as np
import racbf
from tests.agents.held_out import STEPS, step_inputs

export, work = sys.argv[1], sys.argv[2]
model = racbf.load_gamma_model(export)
assert isinstance(model, racbf.OnnxGammaModel)
f_i, f_j = np.load(work + "/f_i.npy"), np.load(work + "/f_j.npy")
np.save(work + "/gamma_pairs.npy", np.stack(model(f_i, f_j)))
f = racbf.SafetyFilter.load(export)
u, gamma = [], []
for seed, t in STEPS:
    scene, ego, ext, others, sizes, u_des, rates = step_inputs(seed, t)
    road = racbf.Road.from_scene(scene)
    out = f.step(ego, ext, others, sizes, u_des, others_yaw_rate=rates, road=road)
    u.append(out.u)
    gamma.append(out.gamma)
np.save(work + "/u.npy", np.array(u))
np.save(work + "/gamma.npy", np.array(gamma))
blocked = sorted(m for m in sys.modules if m == "torch" or m.startswith("torch."))
print(json.dumps({"torch_modules": blocked, "onnxruntime": "onnxruntime" in sys.modules}))
"""


def run_without_torch(export: Path, work: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), str(ROOT), env.get("PYTHONPATH", "")])
    done = subprocess.run(
        [sys.executable, "-c", NO_TORCH + CHILD, str(export), str(work)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        cwd=ROOT,
        env=env,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_exported_filter_without_torch_matches_the_torch_model_of_the_run(trained, tmp_path):
    from racbf.learn.torch_gamma import TorchGammaModel

    run, export = trained
    torch_model = TorchGammaModel.from_run(run)
    f_i, f_j = held_out_features(CONFIG.model)
    assert len(f_i) >= 1000
    np.save(tmp_path / "f_i.npy", f_i)
    np.save(tmp_path / "f_j.npy", f_j)
    child = run_without_torch(export, tmp_path)
    assert child == {"torch_modules": [], "onnxruntime": True}

    # γ of the held-out pairs: onnxruntime (child) against the torch network (here)
    onnx_i, onnx_j = np.load(tmp_path / "gamma_pairs.npy")
    torch_i, torch_j = torch_model(f_i, f_j)
    assert np.abs(onnx_i - torch_i).max() <= 1e-5
    assert np.abs(onnx_j - torch_j).max() <= 1e-5
    assert np.ptp(torch_i) > 1e-2  # γ varies far beyond the tolerance

    # the filter: the torch model's γ through the same filter, the same steps
    filt = racbf.SafetyFilter.load(run)  # the run's torch network, the export's settings
    assert isinstance(filt.gamma_model, TorchGammaModel)
    u, gamma, changed, road_rows = [], [], 0, 0
    for seed, t in STEPS:
        scene, ego, ext, others, sizes, u_des, rates = step_inputs(seed, t)
        road = racbf.Road.from_scene(scene)
        out = filt.step(ego, ext, others, sizes, u_des, others_yaw_rate=rates, road=road)
        u.append(out.u)
        gamma.append(out.gamma)
        changed += bool(out.intervened)
        rows = road.rows(ego[None], ext[None], filt.config.barrier.horizon, filt.config.road)
        road_rows += int(rows.mask.sum())
    u_onnx, gamma_onnx = np.load(tmp_path / "u.npy"), np.load(tmp_path / "gamma.npy")
    assert len(STEPS) >= 100 and u_onnx.shape == (len(STEPS), 2)
    assert np.abs(gamma_onnx - np.array(gamma)).max() <= 1e-5
    assert np.abs(u_onnx - np.array(u)).max() <= 1e-4
    # the comparison is of filtered inputs, on scenes with road rows
    assert changed >= len(STEPS) // 10 and road_rows > 0


def cli_without_torch(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    script = NO_TORCH + "from racbf.cli.app import main\nmain(sys.argv[1:])\n"
    return subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env=env,
    )


def test_cli_without_torch_helps_and_names_what_needs_it(tmp_path):
    """``racbf --help`` and ``racbf version`` run; a command that needs PyTorch says so in one
    line and exits 1."""
    assert cli_without_torch("--help").returncode == 0
    version = cli_without_torch("version")
    assert version.returncode == 0 and "torch none" in version.stdout
    for args in (
        ("train", "--data", str(tmp_path), "--out", str(tmp_path / "run")),
        ("export", "--model", str(tmp_path), "--out", str(tmp_path / "out")),
    ):
        done = cli_without_torch(*args)
        assert done.returncode == 1
        assert done.stderr.strip().splitlines() == [
            f"racbf: error: racbf {args[0]} needs PyTorch: pip install 'racbf[learn]'"
        ]
