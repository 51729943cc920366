"""The torch :class:`racbf.gamma.GammaModel`: the trained :class:`GammaNet` of a run folder.

``TorchGammaModel.from_run(RUN)`` reads ``RUN/config.yaml`` and the tensors-only ``RUN/model.pt``
(``torch.load(weights_only=True)``, :mod:`racbf.learn.checkpoint`). :meth:`TorchGammaModel.onnx`
writes the same computation as an ONNX graph for :class:`racbf.gamma.OnnxGammaModel`.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from racbf.config import config_to_mapping
from racbf.errors import RacbfError
from racbf.gamma import INPUTS, OUTPUTS, FeatureSpec, check_features
from racbf.learn.checkpoint import load_state_dict
from racbf.learn.config import TrainConfig, load_train_config
from racbf.learn.model import GammaNet, feature_names

#: ONNX operator set of the exported graph (onnxruntime ≥ 1.14 runs it)
ONNX_OPSET = 17


def feature_spec(config: TrainConfig) -> FeatureSpec:
    """The :class:`FeatureSpec` of a model trained with ``config``."""
    model = config.model
    raster = None if model.encoder == "none" else config_to_mapping(config.raster)
    return FeatureSpec(
        feature_names(model),
        model.position_scale,
        model.speed_scale,
        model.encoder,
        raster,
        model.gamma_bound,
    )


def load_run(run: str | Path) -> tuple[GammaNet, TrainConfig]:
    """The network and config of a ``racbf train`` run folder (RacbfError for a folder that
    is not one, a model file that is not tensors only, does not match the config or holds
    NaN / inf)."""
    run = Path(run)
    if not run.is_dir():
        raise RacbfError(f"{run}: not a training run directory (run `racbf train`)")
    config = load_train_config(run / "config.yaml")
    net = GammaNet(config.model, len(config.raster.channels))
    return load_state_dict(net, run / "model.pt"), config


class TorchGammaModel:
    """γ from a :class:`GammaNet` (eval mode); see :class:`racbf.gamma.GammaModel`.

    Args:
        net: the network.
        config: the configuration it was trained with.
        device: torch device it runs on.
    """

    def __init__(self, net: GammaNet, config: TrainConfig, device: str = "cpu"):
        self.net = net.to(device).eval()
        self.config, self.device = config, torch.device(device)
        self._spec = feature_spec(config)

    @classmethod
    def from_run(cls, run: str | Path, device: str = "cpu") -> TorchGammaModel:
        return cls(*load_run(run), device=device)

    @property
    def spec(self) -> FeatureSpec:
        return self._spec

    @torch.no_grad()
    def tensors(
        self, features_i: torch.Tensor, features_j: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(γ_i, γ_j) ``[P]`` float64 CPU tensors for ``[P, F]`` feature tensors of a
        state-only model (the network runs in float32 on its device)."""
        if self._spec.uses_rasters:
            raise RacbfError(
                f"encoder {self._spec.encoder!r} needs rasters: score pairs of a scene with "
                "racbf.learn.annotate.SceneGamma"
            )
        f_i = features_i.to(device=self.device, dtype=torch.float32)
        f_j = features_j.to(device=self.device, dtype=torch.float32)
        idx = torch.zeros(f_i.shape[0], dtype=torch.long, device=self.device)
        gamma_i, gamma_j = self.net(None, idx, idx, f_i, f_j)
        return gamma_i.double().cpu(), gamma_j.double().cpu()

    def __call__(
        self, features_i: np.ndarray, features_j: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(γ_i, γ_j) ``[P]`` float64 for ``[P, F]`` features (see :class:`GammaModel`)."""
        f_i, f_j = check_features(self._spec, features_i, features_j, "torch γ model")
        gamma_i, gamma_j = self.tensors(torch.from_numpy(f_i), torch.from_numpy(f_j))
        return gamma_i.numpy(), gamma_j.numpy()

    def onnx(self, opset: int = ONNX_OPSET) -> bytes:
        """The network as ONNX bytes: inputs ``features_i``, ``features_j`` float32 ``[P, F]``,
        outputs ``gamma_i``, ``gamma_j`` float32 ``[P]``, P a dynamic axis (state-only
        models only)."""
        if self._spec.uses_rasters:
            raise RacbfError(
                f"encoder {self._spec.encoder!r}: only state-only models (encoder: none) export"
            )
        graph = _PairGamma(self.net).to("cpu").eval()
        example = torch.zeros(2, self._spec.size)
        buffer = io.BytesIO()
        axes = {name: {0: "pairs"} for name in INPUTS + OUTPUTS}
        with warnings.catch_warnings():  # the TorchScript exporter needs no onnxscript
            warnings.simplefilter("ignore")
            torch.onnx.export(
                graph,
                (example, example),
                buffer,  # type: ignore[arg-type]  # the TorchScript exporter takes a file
                dynamo=False,
                input_names=list(INPUTS),
                output_names=list(OUTPUTS),
                dynamic_axes=axes,
                opset_version=opset,
            )
        self.net.to(self.device)
        return buffer.getvalue()


class _PairGamma(nn.Module):
    """(features_i, features_j) -> (γ_i, γ_j) of a state-only :class:`GammaNet`."""

    def __init__(self, net: GammaNet):
        super().__init__()
        self.net = net

    def forward(
        self, features_i: torch.Tensor, features_j: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.zeros_like(features_i[:, 0], dtype=torch.long)
        return self.net(None, idx, idx, features_i, features_j)
