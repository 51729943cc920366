"""One loader for γ: :func:`load_gamma_model` of a ``racbf export`` or ``racbf train`` folder.

An export folder (``model.json``) gives :class:`racbf.gamma.OnnxGammaModel` and never imports
torch; a training run folder (``config.yaml`` + ``model.pt``) gives
:class:`racbf.learn.torch_gamma.TorchGammaModel`.
"""

from __future__ import annotations

from pathlib import Path

from racbf.errors import RacbfError
from racbf.gamma import MANIFEST, GammaModel, OnnxGammaModel


def load_gamma_model(path: str | Path, device: str = "cpu") -> GammaModel:
    """The γ model of folder ``path``: onnxruntime for an export (``gamma.onnx`` checked
    against the sha256 in ``model.json``), torch for a training run (``device`` only there).
    RacbfError for anything else."""
    path = Path(path)
    if not path.is_dir():
        raise RacbfError(f"{path}: not a folder (expected `racbf export` or `racbf train` output)")
    if (path / MANIFEST).exists():
        return OnnxGammaModel(path)
    if (path / "model.pt").exists() or (path / "config.yaml").exists():
        from racbf.learn.torch_gamma import TorchGammaModel

        return TorchGammaModel.from_run(path, device)
    raise RacbfError(
        f"{path}: neither an export (model.json, gamma.onnx) nor a training run "
        "(config.yaml, model.pt)"
    )
