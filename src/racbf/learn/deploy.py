"""One loader for γ: :func:`load_gamma_model` of a ``racbf export`` or ``racbf train`` folder,
and :func:`load_filter_config`, the filter settings the folder's γ is meant for.

An export folder (``model.json``) gives :class:`racbf.gamma.OnnxGammaModel` and never imports
torch; a training run folder (``config.yaml`` + ``model.pt``) gives
:class:`racbf.learn.torch_gamma.TorchGammaModel`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from racbf.config import config_from_mapping
from racbf.control.filter import FilterConfig
from racbf.errors import RacbfError
from racbf.gamma import MANIFEST, GammaModel, OnnxGammaModel, read_manifest

if TYPE_CHECKING:
    from racbf.learn.config import TrainConfig

#: the filter cost a learned γ is deployed with by default: the closed-loop evaluation's
#: (racbf.pipelines.evaluate.EVAL_COST)
FILTER_COST = "acceleration"


def run_filter_config(base: FilterConfig, train: TrainConfig) -> FilterConfig:
    """``base`` for the γ of a run trained with ``train``: mode ``learned``, the run's α (the
    loss's), barrier and γ bound."""
    return replace(
        base,
        mode="learned",
        alpha=train.loss.alpha,
        barrier=train.barrier,
        gamma_bound=train.model.gamma_bound,
    )


def load_filter_config(path: str | Path) -> FilterConfig:
    """The filter settings of the γ of folder ``path``: an export's ``model.json`` ``filter``;
    for a training run, what ``racbf export`` writes for it by default (cost
    :data:`FILTER_COST`, the run's α and barrier). RacbfError for anything else."""
    path = Path(path)
    if (path / MANIFEST).exists():
        manifest = read_manifest(path)
        return config_from_mapping(FilterConfig, manifest["filter"], f"{path / MANIFEST} filter")
    if (path / "config.yaml").exists():
        from racbf.learn.config import load_train_config

        train = load_train_config(path / "config.yaml")
        return run_filter_config(FilterConfig(cost=FILTER_COST), train)
    raise RacbfError(
        f"{path}: neither an export (model.json, gamma.onnx) nor a training run "
        "(config.yaml, model.pt)"
    )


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
