"""γ as a component: one interface for the responsibility allocation γ(i, x) of a pair (Sec. V-B).

:class:`GammaModel` is what a safety filter, a forensics run or another program needs of γ:

* ``spec``, a :class:`FeatureSpec`: which feature columns the model takes, in which order
  (:func:`racbf.learn.model.feature_names`; computed by :func:`racbf.learn.features.pair_features`
  with the spec's scales), whether it needs a raster encoder (the default state-only model
  has none), and how its γ is bounded where it is used (``gamma_bound``,
  :func:`racbf.constraints.bounded_gamma`);
* ``model(features_i, features_j) -> (gamma_i, gamma_j)``: the pair seen from i and from j,
  ``[P, F]`` arrays in, two ``[P]`` float64 arrays out.

Two implementations: :class:`racbf.learn.torch_gamma.TorchGammaModel` (the trained network of a
``racbf train`` run folder) and :class:`OnnxGammaModel` here (the ``gamma.onnx`` of a ``racbf
export`` folder, run by onnxruntime: no PyTorch needed). :func:`racbf.learn.deploy.load_gamma_model`
picks the right one for a folder.

This module imports neither torch nor onnxruntime at import time.

An export folder holds ``gamma.onnx`` (inputs ``features_i``, ``features_j`` float32 ``[P, F]``,
outputs ``gamma_i``, ``gamma_j`` float32 ``[P]``, P dynamic) and ``model.json`` (:data:`FORMAT`):
the feature spec, the filter and barrier configs γ was trained for, the racbf version, and the
sha256 of the weights the export was made from (``model.pt``) and of ``gamma.onnx``. Loading
checks ``gamma.onnx`` against its sha256 and refuses a mismatch.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from racbf.errors import RacbfError
from racbf.finite import all_finite

FORMAT = "racbf-gamma/1"
MANIFEST = "model.json"
ONNX_FILE = "gamma.onnx"
INPUTS = ("features_i", "features_j")
OUTPUTS = ("gamma_i", "gamma_j")
#: largest model.json read, bytes (a manifest is a few KiB)
MAX_MANIFEST_BYTES = 1 << 20
#: largest gamma.onnx read, bytes (the state-only MLP is ≈ 100 KiB)
MAX_ONNX_BYTES = 256 << 20
#: largest feature width accepted from a manifest
MAX_FEATURES = 4096
#: :attr:`FeatureSpec.gamma_bound` values (:data:`racbf.learn.spec.GAMMA_BOUNDS`)
GAMMA_BOUNDS = ("none", "even_share")


@dataclass(frozen=True)
class FeatureSpec:
    """The inputs a γ model needs.

    Attributes:
        names: feature columns in order (:func:`racbf.learn.model.feature_names`); F = ``size``.
        position_scale: metres per unit of the position features.
        speed_scale: m/s per unit of the speed features.
        encoder: raster encoder of the model, ``"none"`` for the state-only model.
        raster: the raster it encodes (:class:`racbf.data.raster.RasterConfig` as plain data),
            None without encoder.
        gamma_bound: ``"none"`` or ``"even_share"``: the caller clips the model's γ_k to
            ±|½(α h + L_f h)| of the pair (:func:`racbf.constraints.bounded_gamma`); a
            manifest without the key is ``"none"``.
    """

    names: tuple[str, ...]
    position_scale: float
    speed_scale: float
    encoder: str = "none"
    raster: Mapping[str, Any] | None = field(default=None, hash=False)
    gamma_bound: str = "none"

    def __post_init__(self) -> None:
        if self.gamma_bound not in GAMMA_BOUNDS:
            raise ValueError(f"gamma_bound must be one of {GAMMA_BOUNDS}, got {self.gamma_bound!r}")

    @property
    def size(self) -> int:
        """F, the number of feature columns."""
        return len(self.names)

    @property
    def uses_rasters(self) -> bool:
        return self.encoder != "none"

    def to_json(self) -> dict[str, Any]:
        return {
            "names": list(self.names),
            "size": self.size,
            "position_scale": self.position_scale,
            "speed_scale": self.speed_scale,
            "encoder": self.encoder,
            "raster": None if self.raster is None else dict(self.raster),
            "gamma_bound": self.gamma_bound,
        }

    @classmethod
    def from_json(cls, data: object, source: str) -> FeatureSpec:
        """The spec in ``data`` (from :meth:`to_json`); RacbfError naming ``source``."""
        if not isinstance(data, dict):
            raise RacbfError(f"{source}: 'features' must be a mapping")
        names = data.get("names")
        if (
            not isinstance(names, list)
            or not 0 < len(names) <= MAX_FEATURES
            or not all(isinstance(n, str) for n in names)
        ):
            raise RacbfError(
                f"{source}: 'features.names' must be a list of 1 to {MAX_FEATURES} names"
            )
        if data.get("size") != len(names):
            raise RacbfError(f"{source}: 'features.size' is not the number of feature names")
        scales: list[float] = []
        for key in ("position_scale", "speed_scale"):
            value = data.get(key)
            number = math.nan
            if isinstance(value, int | float) and not isinstance(value, bool):
                number = float(value) if abs(value) < 1e300 else math.inf
            if not (math.isfinite(number) and number > 0):
                raise RacbfError(f"{source}: 'features.{key}' must be a number > 0")
            scales.append(number)
        encoder, raster = data.get("encoder"), data.get("raster")
        if not isinstance(encoder, str) or not (raster is None or isinstance(raster, dict)):
            raise RacbfError(f"{source}: 'features.encoder' must be a name, 'raster' a mapping")
        bound = data.get("gamma_bound", "none")
        if bound not in GAMMA_BOUNDS:
            raise RacbfError(
                f"{source}: 'features.gamma_bound' must be one of {list(GAMMA_BOUNDS)}"
            )
        return cls(tuple(names), scales[0], scales[1], encoder, raster, bound)


@runtime_checkable
class GammaModel(Protocol):
    """γ for pairs (module docstring): ``spec`` and ``model(features_i, features_j)``."""

    @property
    def spec(self) -> FeatureSpec: ...

    def __call__(
        self, features_i: np.ndarray, features_j: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(γ_i, γ_j) ``[P]`` float64 for features ``[P, F]`` of the pairs seen from i and j."""
        ...


def check_features(
    spec: FeatureSpec, features_i: object, features_j: object, where: str
) -> tuple[np.ndarray, np.ndarray]:
    """Both feature arrays as float32 ``[P, F]`` (F = ``spec.size``); RacbfError naming
    ``where`` for another shape, unequal P or a non-finite value."""
    out = []
    for name, value in zip(INPUTS, (features_i, features_j), strict=True):
        array = np.asarray(value, dtype=np.float32)
        if array.ndim != 2 or array.shape[1] != spec.size:
            raise RacbfError(
                f"{where}: {name} must have shape [P, {spec.size}], got {list(array.shape)}"
            )
        if not all_finite(array):
            raise RacbfError(f"{where}: {name} holds a non-finite value")
        out.append(np.ascontiguousarray(array))
    if out[0].shape[0] != out[1].shape[0]:
        raise RacbfError(
            f"{where}: features_i and features_j differ in pairs "
            f"({out[0].shape[0]} vs {out[1].shape[0]})"
        )
    return out[0], out[1]


def sha256_of(path: str | Path) -> str:
    """Hex sha256 of the file ``path`` (read in blocks)."""
    with Path(path).open("rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def read_bounded(path: Path, limit: int, what: str) -> bytes:
    """The bytes of ``path`` if it is a file of at most ``limit`` bytes (RacbfError otherwise)."""
    try:
        size = path.stat().st_size
    except FileNotFoundError as err:
        raise RacbfError(f"{path}: {what} not found") from err
    if not path.is_file():
        raise RacbfError(f"{path}: {what} is not a file")
    if size > limit:
        raise RacbfError(f"{path}: {what} of {size} bytes is larger than the {limit} allowed")
    data = path.read_bytes()
    if len(data) > limit:  # grew since the check
        raise RacbfError(f"{path}: {what} is larger than the {limit} bytes allowed")
    return data


def read_manifest(folder: str | Path) -> dict[str, Any]:
    """``folder/model.json`` checked for :data:`FORMAT`, its keys and the sha256 entries."""
    path = Path(folder) / MANIFEST
    raw = read_bounded(path, MAX_MANIFEST_BYTES, "export manifest")
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RacbfError(f"{path}: not a JSON file ({' '.join(str(err).split())})") from err
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise RacbfError(f"{path}: not a racbf export manifest (expected format {FORMAT!r})")
    missing = [
        k for k in ("features", "filter", "barrier", "racbf_version", "sha256") if k not in data
    ]
    if missing:
        raise RacbfError(f"{path}: missing key {missing[0]!r}")
    digests = data["sha256"]
    if not isinstance(digests, dict) or not all(
        isinstance(digests.get(k), str) and len(digests[k]) == 64 for k in ("model.pt", ONNX_FILE)
    ):
        raise RacbfError(f"{path}: 'sha256' must give the hex sha256 of model.pt and {ONNX_FILE}")
    data["features"] = FeatureSpec.from_json(data["features"], str(path))
    return data


class OnnxGammaModel:
    """γ from the ``gamma.onnx`` of an export folder, run by onnxruntime (no torch).

    Args:
        folder: a ``racbf export`` folder (``model.json`` + ``gamma.onnx``).
        threads: onnxruntime intra-op threads (1: a few pairs per call gain nothing from more).
    """

    def __init__(self, folder: str | Path, threads: int = 1):
        self.folder = Path(folder)
        self.manifest = read_manifest(self.folder)
        self._spec: FeatureSpec = self.manifest["features"]
        if self._spec.uses_rasters:
            raise RacbfError(
                f"{self.folder / MANIFEST}: encoder {self._spec.encoder!r} needs rasters; "
                "an export holds state-only models (encoder: none)"
            )
        path = self.folder / ONNX_FILE
        data = read_bounded(path, MAX_ONNX_BYTES, "ONNX model")
        digest = hashlib.sha256(data).hexdigest()
        if digest != self.manifest["sha256"][ONNX_FILE]:
            raise RacbfError(
                f"{path}: sha256 {digest[:12]}… does not match the "
                f"{self.manifest['sha256'][ONNX_FILE][:12]}… in {MANIFEST}; refused"
            )
        self._runtime = _inference(data, threads, path)
        names = tuple(i.name for i in self._runtime.get_inputs())
        widths = [i.shape[-1] for i in self._runtime.get_inputs()]
        if names != INPUTS or widths != [self._spec.size] * 2:
            raise RacbfError(
                f"{path}: inputs {list(names)} of width {widths} do not match {MANIFEST} "
                f"({list(INPUTS)} of width {self._spec.size})"
            )

    @property
    def spec(self) -> FeatureSpec:
        return self._spec

    def __call__(
        self, features_i: np.ndarray, features_j: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(γ_i, γ_j) ``[P]`` float64 for ``[P, F]`` features (see :class:`GammaModel`)."""
        f_i, f_j = check_features(self._spec, features_i, features_j, str(self.folder))
        if f_i.shape[0] == 0:
            return np.zeros(0), np.zeros(0)
        gamma_i, gamma_j = self._runtime.run(
            list(OUTPUTS), dict(zip(INPUTS, (f_i, f_j), strict=True))
        )
        return np.asarray(gamma_i, dtype=np.float64), np.asarray(gamma_j, dtype=np.float64)


def _inference(data: bytes, threads: int, path: Path):
    """An onnxruntime CPU inference of the model bytes ``data``."""
    try:
        import onnxruntime as ort
    except ImportError as err:
        raise RacbfError(
            f"{path}: onnxruntime is not installed (pip install 'racbf[deploy]')"
        ) from err
    options = ort.SessionOptions()
    options.intra_op_num_threads = max(1, threads)
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own classes for a malformed graph
        first = " ".join(str(err).split())[:200] or type(err).__name__
        raise RacbfError(f"{path}: not a loadable ONNX model ({first})") from err
