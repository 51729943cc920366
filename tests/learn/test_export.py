"""`racbf export` and the γ interface (racbf.gamma, racbf.learn.torch_gamma, racbf.learn.deploy).

The exported graph is run by onnxruntime in a subprocess where ``import torch`` fails, and its γ
is compared with the torch network of the run and with a numpy forward pass of ``model.pt``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from racbf import atomic
from racbf.config import config_from_mapping, config_to_yaml
from racbf.control.filter import FilterConfig
from racbf.data import pairs
from racbf.learn.checkpoint import save_state_dict
from racbf.learn.config import TrainConfig
from racbf.learn.features import pair_features
from racbf.learn.loss import LossConfig
from racbf.learn.model import TYPE_GROUPS, GammaNet, ModelConfig, feature_names
from racbf.learn.torch_gamma import TorchGammaModel
from tests.learn.scenes import traffic_scene

CLI = [sys.executable, "-m", "racbf.cli"]
# a run with a non-default α and the paper's penalty output next to the default projection
RUN_CONFIGS = {
    "projected": TrainConfig(loss=LossConfig(alpha=0.7)),
    "penalty": TrainConfig(model=ModelConfig(pair_output="penalty", type_features=True)),
}
#: blocks every import of torch (and its submodules) in the subprocess
NO_TORCH = textwrap.dedent(
    """
    import importlib.abc, sys

    class NoTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError(f"{name} is blocked in this test")
            return None

    sys.meta_path.insert(0, NoTorch())
    """
)


def seeded_run(folder: Path, config: TrainConfig, seed: int = 0) -> Path:
    """A run folder (config.yaml + model.pt) holding a GammaNet with seeded random weights
    that keep activations of order 1 (so γ spans far more than the tolerance)."""
    folder.mkdir(parents=True)
    torch.manual_seed(seed)
    net = GammaNet(config.model, len(config.raster.channels))
    with torch.no_grad():
        for param in net.parameters():
            fan_in = param.shape[1] if param.ndim == 2 else 10
            param.normal_(0.0, 1.5 / fan_in**0.5)
        if net.type_pairs is not None:  # γ ≡ 0 for pedestrian-vehicle and other-other pairs
            for a, b in ((0, 1), (1, 0), (3, 3)):
                net.type_pairs[a, b] = 0.0
    save_state_dict(net, folder / "model.pt")
    atomic.write_text(folder / "config.yaml", config_to_yaml(config))
    return folder


def real_features(config: ModelConfig, count: int = 1200) -> tuple[np.ndarray, np.ndarray]:
    """Features ``[P, F]`` (P ≥ ``count``) of the pairs of small traffic scenes, from i and j."""
    parts_i, parts_j, total, seed = [], [], 0, 0
    while total < count:
        scene = traffic_scene(seed, agents=6, steps=40)
        scene = replace(scene, agent_types=[TYPE_GROUPS[(seed + a) % 4] for a in range(6)])
        rows = torch.as_tensor(pairs(scene, vehicles_only=False))
        f_i, f_j = pair_features(scene, rows[:, 0], rows[:, 1], rows[:, 2], config)
        parts_i.append(f_i.numpy())
        parts_j.append(f_j.numpy())
        total, seed = total + len(rows), seed + 1
    return np.concatenate(parts_i), np.concatenate(parts_j)


def numpy_gamma(run: Path, config: ModelConfig, f_i: np.ndarray, f_j: np.ndarray):
    """γ from ``model.pt`` by a numpy forward pass of the MLP head (Linear, leaky ReLU, ...,
    Linear) and the pair output of :mod:`racbf.learn.model`, in float64."""
    state = {k: v.double().numpy() for k, v in torch.load(run / "model.pt").items()}
    weights = [state[k] for k in sorted(state) if k.endswith(".weight")]
    biases = [state[k] for k in sorted(state) if k.endswith(".bias")]
    order = np.argsort([int(k.split(".")[1]) for k in sorted(state) if k.endswith(".weight")])
    weights, biases = [weights[k] for k in order], [biases[k] for k in order]

    def score(x):
        for w, b, slope in zip(weights[:-1], biases[:-1], config.negative_slopes, strict=True):
            x = x @ w.T + b
            x = np.where(x > 0, x, slope * x)
        return (x @ weights[-1].T + biases[-1])[:, 0]

    s_i, s_j = score(f_i.astype(np.float64)), score(f_j.astype(np.float64))
    if config.pair_output == "projected":
        shift = np.minimum(0.0, (s_i + s_j) / 2)
        s_i, s_j = s_i - shift, s_j - shift
    if "type_pairs" in state:  # the type-pair gate: i's and j's group from i's type columns
        k = list(feature_names(config)).index("vehicle_i")
        own, other = f_i[:, k : k + 3], f_i[:, k + 3 : k + 6]
        group_i = np.where(own.any(1), own.argmax(1), 3)
        group_j = np.where(other.any(1), other.argmax(1), 3)
        learned = state["type_pairs"][group_i, group_j]
        s_i, s_j = s_i * learned, s_j * learned
    return s_i, s_j


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=300, check=False)


@pytest.fixture(scope="module", params=sorted(RUN_CONFIGS))
def exported(request, tmp_path_factory):
    """(run folder, export folder, TrainConfig) exported by the real CLI."""
    root = tmp_path_factory.mktemp(f"export_{request.param}")
    config = RUN_CONFIGS[request.param]
    run = seeded_run(root / "run", config)
    done = cli("export", "--model", str(run), "--out", str(root / "out"))
    assert done.returncode == 0, done.stderr
    assert "wrote" in done.stdout
    return run, root / "out", config


def test_onnx_gamma_without_torch_matches_the_torch_model(exported, tmp_path):
    run, out, config = exported
    f_i, f_j = real_features(config.model)
    assert len(f_i) >= 1000
    np.save(tmp_path / "f_i.npy", f_i)
    np.save(tmp_path / "f_j.npy", f_j)
    script = NO_TORCH + textwrap.dedent(
        f"""
        import numpy as np
        import racbf

        model = racbf.load_gamma_model({str(out)!r})
        assert isinstance(model, racbf.OnnxGammaModel) and isinstance(model, racbf.GammaModel)
        f_i, f_j = np.load({str(tmp_path / "f_i.npy")!r}), np.load({str(tmp_path / "f_j.npy")!r})
        g_i, g_j = model(f_i, f_j)
        np.save({str(tmp_path / "g.npy")!r}, np.stack((g_i, g_j)))
        print(list(model.spec.names))
        assert not any(m == "torch" or m.startswith("torch.") for m in sys.modules)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(list(feature_names(config.model)))
    onnx_i, onnx_j = np.load(tmp_path / "g.npy")
    torch_i, torch_j = TorchGammaModel.from_run(run)(f_i, f_j)
    assert np.abs(onnx_i - torch_i).max() <= 1e-5
    assert np.abs(onnx_j - torch_j).max() <= 1e-5
    # both against an independent float64 forward pass of the weights
    ref_i, ref_j = numpy_gamma(run, config.model, f_i, f_j)
    assert np.abs(torch_i - ref_i).max() <= 1e-4 and np.abs(torch_j - ref_j).max() <= 1e-4
    assert np.ptp(ref_i) > 0.5  # γ varies far beyond the tolerance
    if config.model.type_features:  # the gate runs in the exported graph too
        gated = ref_i == 0
        assert 0 < gated.mean() < 0.9 and (onnx_i[gated] == 0).all() and (onnx_j[gated] == 0).all()
    if config.model.pair_output == "projected":
        assert (onnx_i + onnx_j >= 0).all()


def test_manifest_holds_spec_configs_and_digests(exported):
    run, out, config = exported
    manifest = json.loads((out / "model.json").read_text())
    assert manifest["format"] == "racbf-gamma/1" and manifest["racbf_version"] == "0.1.0"
    features = manifest["features"]
    assert features["names"] == list(feature_names(config.model))
    assert features["size"] == len(features["names"])
    assert features["encoder"] == "none" and features["raster"] is None
    assert features["position_scale"] == config.model.position_scale
    digests = manifest["sha256"]
    assert digests["model.pt"] == hashlib.sha256((run / "model.pt").read_bytes()).hexdigest()
    assert digests["gamma.onnx"] == hashlib.sha256((out / "gamma.onnx").read_bytes()).hexdigest()
    filt = config_from_mapping(FilterConfig, manifest["filter"], "model.json")
    assert filt.mode == "learned" and filt.alpha == config.loss.alpha
    assert filt.barrier == config.barrier
    assert manifest["barrier"] == yaml.safe_load(config_to_yaml(config))["barrier"]
    assert manifest["check"]["pairs"] == 1024 and manifest["check"]["max_abs_diff"] <= 1e-5
    assert (out / "config.yaml").is_file()


def test_filter_cost_is_the_evaluation_cost():
    from racbf.pipelines.evaluate import EVAL_COST
    from racbf.pipelines.export import FILTER_COST

    assert FILTER_COST == EVAL_COST


def test_import_racbf_and_the_interface_need_no_torch():
    script = NO_TORCH + (
        "import racbf\nracbf.GammaModel\nracbf.FeatureSpec\nracbf.load_gamma_model\n"
        "assert 'torch' not in sys.modules and 'onnxruntime' not in sys.modules\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr


def test_load_gamma_model_of_a_run_is_the_torch_model(exported):
    import racbf

    run, _, config = exported
    model = racbf.load_gamma_model(run)
    assert isinstance(model, TorchGammaModel) and isinstance(model, racbf.GammaModel)
    assert model.spec.names == feature_names(config.model)
    f_i, f_j = real_features(config.model, count=10)
    g_i, g_j = model(f_i, f_j)
    ref_i, ref_j = numpy_gamma(run, config.model, f_i, f_j)
    assert g_i.dtype == np.float64 and g_i.shape == (len(f_i),)
    np.testing.assert_allclose(g_i, ref_i, atol=1e-4)
    np.testing.assert_allclose(g_j, ref_j, atol=1e-4)


def test_scene_gamma_runs_the_torch_model(exported):
    """SceneGamma of a state-only run gives the γ of its TorchGammaModel on the scene's
    pair features."""
    from racbf.learn.annotate import SceneGamma
    from racbf.learn.deploy import load_gamma_model

    run, _, config = exported
    scene = traffic_scene(7, agents=4, steps=12)
    rows = pairs(scene)
    gamma_i, gamma_j = SceneGamma(load_gamma_model(run))(scene, rows[:, 2], rows[:, 0], rows[:, 1])
    t = torch.as_tensor(rows)
    f_i, f_j = pair_features(scene, t[:, 0], t[:, 1], t[:, 2], config.model)
    ref_i, ref_j = numpy_gamma(run, config.model, f_i.numpy(), f_j.numpy())
    np.testing.assert_allclose(gamma_i, ref_i, atol=1e-4)
    np.testing.assert_allclose(gamma_j, ref_j, atol=1e-4)


def test_empty_batch_gives_empty_gamma(exported):
    import racbf

    model = racbf.load_gamma_model(exported[1])
    g_i, g_j = model(np.zeros((0, model.spec.size)), np.zeros((0, model.spec.size)))
    assert g_i.shape == g_j.shape == (0,)


def test_export_refuses_a_raster_model(tmp_path):
    config = replace(TrainConfig(), model=ModelConfig(encoder="small_cnn", feature_dim=8))
    run = seeded_run(tmp_path / "run", config)
    done = cli("export", "--model", str(run), "--out", str(tmp_path / "out"))
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and str(run) in lines[0] and "small_cnn" in lines[0]
    assert not (tmp_path / "out").exists()


def test_scene_gamma_of_an_export_runs_onnx_and_matches_the_run(exported):
    """SceneGamma of the export folder (the route of `--model` in forensics,
    evaluate and responsibility) scores with onnxruntime, with the run's training config."""
    from racbf.gamma import OnnxGammaModel
    from racbf.learn.annotate import SceneGamma, annotate
    from racbf.learn.deploy import load_gamma_model

    run, out, config = exported
    predictor = SceneGamma(load_gamma_model(out))
    assert isinstance(predictor.model, OnnxGammaModel) and predictor.config == config
    scene = traffic_scene(8, agents=5, steps=15)
    rows = pairs(scene)
    onnx_table = annotate(predictor, scene, rows)
    torch_table = annotate(SceneGamma(load_gamma_model(run)), scene, rows)
    for key in ("gamma_i", "gamma_j", "constraint_i", "constraint_j"):
        assert np.abs(onnx_table[key] - torch_table[key]).max() <= 1e-5
    assert np.array_equal(onnx_table["h"], torch_table["h"])


def test_responsibility_cli_takes_an_export_on_real_data(tmp_path, shared_data):
    from racbf.pipelines.export import export_model

    run = seeded_run(tmp_path / "run", RUN_CONFIGS["projected"])
    out = export_model(run, tmp_path / "out").out
    scenario = shared_data / "av2" / "motion_forecasting"
    tables = {}
    for name, model in (("run", run), ("export", out)):
        target = tmp_path / f"{name}.csv"
        done = cli(
            "responsibility", "--model", str(model), "--source", "av2",
            "--path", str(scenario), "--out", str(target),
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        with target.open() as handle:
            tables[name] = list(csv.DictReader(handle))
    assert len(tables["run"]) == len(tables["export"]) > 100
    for key in ("gamma_i", "gamma_j"):
        a = np.array([float(r[key]) for r in tables["run"]])
        b = np.array([float(r[key]) for r in tables["export"]])
        assert np.abs(a - b).max() <= 1e-5 and np.ptp(a) > 0.1
