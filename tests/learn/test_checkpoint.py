"""Tensors-only model files (racbf.learn.checkpoint): round trip and refusal of anything else."""

from __future__ import annotations

import hashlib
import logging
import shutil
import subprocess

import pytest
import torch

from racbf.errors import RacbfError
from racbf.learn.checkpoint import load_state_dict, read_state_dict, save_state_dict
from racbf.learn.config import TrainConfig, config_to_yaml
from racbf.learn.model import GammaNet, ModelConfig


class Payload:
    """Pickles into a call that writes a marker file: what a hostile checkpoint would do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_round_trip(tmp_path):
    torch.manual_seed(0)
    net = GammaNet(ModelConfig(encoder="small_cnn", lane_features=False), 6).eval()
    save_state_dict(net, tmp_path / "model.pt")
    torch.manual_seed(1)
    other = load_state_dict(
        GammaNet(ModelConfig(encoder="small_cnn", lane_features=False), 6), tmp_path / "model.pt"
    )
    other.eval()
    x = torch.rand(2, 6, 64, 64), torch.zeros(3, dtype=torch.long), torch.randn(3, 6)
    assert torch.equal(
        net.pair_scores(x[0], x[1], x[1], x[2], x[2])[0],
        other.pair_scores(x[0], x[1], x[1], x[2], x[2])[0],
    )
    # no temp file left; the checksum beside the model is that of its bytes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt", "model.pt.sha256"]
    digest = hashlib.sha256((tmp_path / "model.pt").read_bytes()).hexdigest()
    assert (tmp_path / "model.pt.sha256").read_text() == f"{digest}  model.pt\n"
    if shutil.which("sha256sum"):  # the format of coreutils: `sha256sum -c` checks it
        done = subprocess.run(
            ["sha256sum", "-c", "model.pt.sha256"], cwd=tmp_path, capture_output=True, check=False
        )
        assert done.returncode == 0, done.stderr


def test_code_in_a_checkpoint_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"w": torch.zeros(1), "evil": Payload(marker)}, tmp_path / "model.pt")
    with pytest.raises(RacbfError, match="refused"):
        read_state_dict(tmp_path / "model.pt")
    assert not marker.exists()


@pytest.mark.parametrize("content", [[torch.zeros(2)], {"a": 1.0}, {3: torch.zeros(1)}])
def test_non_state_dicts_are_refused(tmp_path, content):
    torch.save(content, tmp_path / "model.pt")
    with pytest.raises(RacbfError, match="tensors-only"):
        read_state_dict(tmp_path / "model.pt")


def test_garbage_and_mismatch(tmp_path):
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(RacbfError, match="text.pt"):
        read_state_dict(tmp_path / "text.pt")
    save_state_dict(GammaNet(ModelConfig(encoder="none"), 6), tmp_path / "mlp.pt")
    with pytest.raises(RacbfError, match="does not match"):
        load_state_dict(
            GammaNet(ModelConfig(encoder="small_cnn", lane_features=False), 6), tmp_path / "mlp.pt"
        )
    with pytest.raises(RacbfError, match="shape"):
        load_state_dict(
            GammaNet(ModelConfig(encoder="none", hidden=(64, 128)), 6), tmp_path / "mlp.pt"
        )
    with pytest.raises(RacbfError, match="not found"):
        read_state_dict(tmp_path / "missing.pt")


def test_identical_weights_give_identical_bytes(tmp_path):
    torch.manual_seed(0)
    net = GammaNet(ModelConfig(encoder="none"), 6)
    save_state_dict(net, tmp_path / "a.pt")
    save_state_dict(net, tmp_path / "sub_dir_other_name.pt")
    save_state_dict(net, tmp_path / "a.pt")  # over an existing file
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "sub_dir_other_name.pt").read_bytes()
    import zipfile

    names = zipfile.ZipFile(tmp_path / "a.pt").namelist()
    assert all(not n.startswith((".a.pt", "a/")) for n in names)  # no file-derived folder


@pytest.mark.parametrize(
    ("value", "kind"), [(float("nan"), "nan"), (float("inf"), "inf"), (float("-inf"), "inf")]
)
def test_non_finite_weights_are_refused(tmp_path, value, kind):
    net = GammaNet(ModelConfig(encoder="none"), 6)
    state = {k: v.clone() for k, v in net.state_dict().items()}
    state["head.2.weight"][3, 1] = value
    torch.save(state, tmp_path / "model.pt")
    with pytest.raises(RacbfError) as err:
        load_state_dict(GammaNet(ModelConfig(encoder="none"), 6), tmp_path / "model.pt")
    assert str(err.value) == (
        f"{tmp_path / 'model.pt'}: model has non-finite weights ({kind}) in head.2.weight"
    )
    with torch.no_grad():
        net.head[2].weight[0, 0] = value
    with pytest.raises(RacbfError, match="not written, the model has non-finite weights"):
        save_state_dict(net, tmp_path / "new.pt")
    assert not (tmp_path / "new.pt").exists()


FULL_DISK = """
import resource, signal, sys
import torch
from racbf.errors import RacbfError
from racbf.learn.checkpoint import save_state_dict
from racbf.learn.model import GammaNet, ModelConfig
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
try:
    save_state_dict(GammaNet(ModelConfig(encoder="small_cnn", lane_features=False), 6), sys.argv[1])
except RacbfError as err:
    print(err)
    sys.exit(3)
"""


def test_a_full_disk_leaves_the_previous_file_intact(tmp_path):
    import subprocess
    import sys

    target = tmp_path / "model.pt"
    save_state_dict(GammaNet(ModelConfig(encoder="none"), 6), target)
    before = target.read_bytes()
    done = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(target)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 3, done.stderr
    assert done.stdout.startswith(f"{target}: could not be written (File too large)")
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt", "model.pt.sha256"]
    assert read_state_dict(target)  # the previous file still matches its checksum


def flip_weight_bytes(path, name: str, count: int = 50) -> None:
    """Flip ``count`` bytes of the raw data of tensor ``name`` inside the model file ``path``
    (found by its bytes: torch stores tensor data uncompressed), keeping the file loadable."""
    data = bytearray(path.read_bytes())
    raw = torch.load(path, weights_only=True)[name].numpy().tobytes()
    start = bytes(data).index(raw)
    for k in range(count):
        data[start + 4 * k + 1] ^= 0xFF
    path.write_bytes(bytes(data))


def test_flipped_bytes_are_refused_and_nothing_changes_results(tmp_path):
    net = GammaNet(ModelConfig(encoder="none"), 6)
    save_state_dict(net, tmp_path / "model.pt")
    flip_weight_bytes(tmp_path / "model.pt", "head.0.weight")
    changed = torch.load(tmp_path / "model.pt", weights_only=True)["head.0.weight"]
    assert not torch.equal(changed, net.state_dict()["head.0.weight"])  # loadable, and wrong
    with pytest.raises(RacbfError) as err:
        load_state_dict(GammaNet(ModelConfig(encoder="none"), 6), tmp_path / "model.pt")
    assert str(err.value) == (
        f"{tmp_path / 'model.pt'}: does not match its checksum in model.pt.sha256 (the file is "
        "corrupt or was changed after training); retrain or restore the run"
    )


def test_every_loader_of_a_run_verifies_the_checksum(tmp_path):
    """The two loaders of ``RUN/model.pt``: SceneGamma (responsibility, forensics,
    evaluation) and evaluate_run."""
    from racbf.learn.annotate import SceneGamma
    from racbf.learn.deploy import load_gamma_model
    from racbf.learn.train import evaluate_run

    config = TrainConfig()
    (tmp_path / "config.yaml").write_text(config_to_yaml(config))
    save_state_dict(GammaNet(config.model, len(config.raster.channels)), tmp_path / "model.pt")
    assert SceneGamma(load_gamma_model(tmp_path)) is not None
    flip_weight_bytes(tmp_path / "model.pt", "head.0.weight")
    for load in (
        lambda: SceneGamma(load_gamma_model(tmp_path)),
        lambda: evaluate_run(tmp_path, [], []),
    ):
        with pytest.raises(RacbfError, match="model.pt: does not match its checksum"):
            load()


def test_a_model_without_checksum_loads_with_a_warning(tmp_path, caplog):
    """Run folders written before checksums were recorded."""
    net = GammaNet(ModelConfig(encoder="none"), 6)
    save_state_dict(net, tmp_path / "model.pt")
    (tmp_path / "model.pt.sha256").unlink()
    with caplog.at_level(logging.WARNING, logger="racbf.learn.checkpoint"):
        state = read_state_dict(tmp_path / "model.pt")
    assert all(torch.equal(state[k], v) for k, v in net.state_dict().items())
    assert [r.getMessage() for r in caplog.records] == [
        (
            f"{tmp_path / 'model.pt'}: no checksum (model.pt.sha256), so its integrity is not "
            "checked; retrain, or record it with `sha256sum model.pt > model.pt.sha256` once "
            "the file is known to be good"
        )
    ]


@pytest.mark.parametrize("text", ["", "abc  model.pt\n", "x" * 5000])
def test_a_malformed_checksum_file_is_refused(tmp_path, text):
    save_state_dict(GammaNet(ModelConfig(encoder="none"), 6), tmp_path / "model.pt")
    (tmp_path / "model.pt.sha256").write_text(text)
    with pytest.raises(RacbfError) as err:
        read_state_dict(tmp_path / "model.pt")
    assert str(err.value) == (
        f"{tmp_path / 'model.pt.sha256'}: not a checksum line (expected `<sha256>  model.pt`)"
    )


def test_a_model_path_that_is_not_a_regular_file_is_refused(tmp_path):
    with pytest.raises(RacbfError, match="not a regular file"):
        read_state_dict(tmp_path)
