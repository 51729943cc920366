"""``racbf export``: a trained γ as an ONNX graph that runs without PyTorch.

From a ``racbf train`` run folder (state-only model, ``encoder: none``), writes into ``--out``
(the output policy of :func:`racbf.atomic.output_dir`):

    gamma.onnx    the network (:meth:`racbf.learn.torch_gamma.TorchGammaModel.onnx`; inputs
                  ``features_i``, ``features_j`` float32 [P, F], outputs ``gamma_i``,
                  ``gamma_j`` float32 [P], P dynamic)
    model.json    :data:`racbf.gamma.FORMAT`: the feature spec, the :class:`FilterConfig` γ is
                  meant for (mode ``learned``, the run's α and barrier), the barrier config, the
                  racbf version, the sha256 of the run's ``model.pt`` and of ``gamma.onnx``, the
                  run's full training config (``train``: so
                  :class:`racbf.learn.annotate.SceneGamma`, and every ``--model``
                  that goes through it, takes the folder) and the export-time check of the
                  graph against the torch network
    config.yaml   the :class:`ExportConfig` used

:func:`racbf.load_gamma_model` reads the folder back (:class:`racbf.gamma.OnnxGammaModel`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import racbf
from racbf import atomic
from racbf.config import config_to_mapping, config_to_yaml, validate_finite
from racbf.control.filter import FilterConfig
from racbf.errors import RacbfError
from racbf.gamma import FORMAT, MANIFEST, ONNX_FILE, OnnxGammaModel, sha256_of
from racbf.learn.deploy import FILTER_COST, run_filter_config
from racbf.learn.torch_gamma import ONNX_OPSET, TorchGammaModel, load_run


@dataclass(frozen=True)
class ExportConfig:
    """How a run is exported.

    Attributes:
        filter: the filter settings written to ``model.json`` (mode, α and barrier are replaced
            by ``learned`` and the run's α and barrier).
        opset: ONNX operator set of the graph.
        check_pairs: random feature pairs on which the graph is compared with the torch
            network at export (0: no check; needs onnxruntime).
        tolerance: largest |γ_onnx − γ_torch| / max(1, |γ_torch|) accepted there (float32
            rounds a γ of order 10 at ≈ 1e-6).
    """

    filter: FilterConfig = field(
        default_factory=lambda: FilterConfig(mode="learned", cost=FILTER_COST)
    )
    opset: int = ONNX_OPSET
    check_pairs: int = 1024
    tolerance: float = 1e-5

    def __post_init__(self) -> None:
        validate_finite(self)
        if not 7 <= self.opset <= 23:
            raise ValueError(f"opset must lie in [7, 23], got {self.opset}")
        if not 0 <= self.check_pairs <= 1_000_000:
            raise ValueError(f"check_pairs must lie in [0, 1000000], got {self.check_pairs}")
        if not self.tolerance > 0:
            raise ValueError(f"tolerance must be > 0, got {self.tolerance}")


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_model` wrote.

    Attributes:
        out: the export folder.
        features: F, the feature columns of the model.
        sha256: hex sha256 of ``model.pt`` and ``gamma.onnx``.
        max_abs_diff: largest |γ_onnx − γ_torch| / max(1, |γ_torch|) on the check pairs
            (None: not checked).
    """

    out: Path
    features: int
    sha256: dict[str, str]
    max_abs_diff: float | None


def export_model(
    model: str | Path, out: str | Path, config: ExportConfig | None = None, overwrite: bool = False
) -> ExportResult:
    """Export the run folder ``model`` into ``out`` (module docstring)."""
    config = ExportConfig() if config is None else config
    model, out = Path(model), Path(out)
    with atomic.output_dir(out, overwrite=overwrite, inputs=[model]) as staging:
        net, train = load_run(model)
        torch_model = TorchGammaModel(net, train)
        if torch_model.spec.uses_rasters:
            raise RacbfError(
                f"{model}: encoder {train.model.encoder!r} needs rasters; only state-only models "
                "(model.encoder: none) can be exported"
            )
        graph = torch_model.onnx(config.opset)
        atomic.write_bytes(staging / ONNX_FILE, graph)
        digests = {"model.pt": sha256_of(model / "model.pt"), ONNX_FILE: _sha256(graph)}
        filter_config = run_filter_config(config.filter, train)
        manifest = {
            "format": FORMAT,
            "racbf_version": racbf.__version__,
            "features": torch_model.spec.to_json(),
            "pair_output": train.model.pair_output,
            "filter": config_to_mapping(filter_config),
            "barrier": config_to_mapping(train.barrier),
            "train": config_to_mapping(train),
            "sha256": digests,
            "check": None,
        }
        atomic.write_json(staging / MANIFEST, manifest)
        diff = _check(torch_model, staging, out, config)
        if diff is not None:
            manifest["check"] = {"pairs": config.check_pairs, "max_abs_diff": diff}
            atomic.write_json(staging / MANIFEST, manifest)
        atomic.write_text(staging / "config.yaml", config_to_yaml(config))
    return ExportResult(out, torch_model.spec.size, digests, diff)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _check(
    torch_model: TorchGammaModel, folder: Path, out: Path, config: ExportConfig
) -> float | None:
    """max |γ_onnx − γ_torch| / max(1, |γ_torch|) on ``check_pairs`` seeded random feature
    pairs, the export staged in ``folder`` (None when not checked); RacbfError naming ``out``
    above ``tolerance``."""
    if config.check_pairs == 0:
        return None
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return None
    rng = np.random.default_rng(0)
    shape = (config.check_pairs, torch_model.spec.size)
    f_i, f_j = (rng.normal(size=shape).astype(np.float32) for _ in range(2))
    onnx_gamma = OnnxGammaModel(folder)(f_i, f_j)
    torch_gamma = torch_model(f_i, f_j)
    diff = max(
        float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))
        for a, b in zip(onnx_gamma, torch_gamma, strict=True)
    )
    if not diff <= config.tolerance:
        raise RacbfError(
            f"{out / ONNX_FILE}: the graph differs from the torch network by {diff:.3g} "
            f"(> {config.tolerance:g}); not exported"
        )
    return diff
