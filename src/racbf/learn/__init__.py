"""Learning the responsibility allocation γ(i, x) from demonstrations (paper Sec. IV, V-B).

Modules, in the order data flows:

* :mod:`~racbf.learn.dataset`: per (pair, step) samples — c_k (eq. 8), worst case (eq. 6),
  relative states, raster keys — and the (scene, step) batches that share raster encodings.
* :mod:`~racbf.learn.model`: the γ network (ResNet-18 / small CNN / no image, MLP head) and the
  Σγ ≥ 0 pair outputs.
* :mod:`~racbf.learn.loss`: eq. 11 with the maximum-likelihood regulariser.
* :mod:`~racbf.learn.config`: :class:`TrainConfig` and its YAML loader.
* :mod:`~racbf.learn.train`: the Lightning module and :func:`fit` (``racbf train``).
* :mod:`~racbf.learn.checkpoint`: tensors-only ``model.pt`` and its checksum.
* :mod:`~racbf.learn.resume`: the run's Lightning checkpoints, for ``--resume``.
* :mod:`~racbf.learn.annotate`: :class:`SceneGamma` (γ of a scene's pairs by a
  :class:`racbf.GammaModel`) and ``racbf responsibility`` rows.
* :mod:`~racbf.learn.identifiability`: QP demonstrators with a known γ*, recovery metrics.

Names below are imported on first use, so ``import racbf.learn`` stays light.
"""

from __future__ import annotations

from importlib import import_module

_EXPORTS = {
    "GammaNet": "model",
    "ModelConfig": "model",
    "LossConfig": "loss",
    "responsibility_loss": "loss",
    "TrainConfig": "config",
    "load_train_config": "config",
    "fit": "train",
    "SceneGamma": "annotate",
}
__all__ = [
    "GammaNet",
    "LossConfig",
    "ModelConfig",
    "SceneGamma",
    "TrainConfig",
    "fit",
    "load_train_config",
    "responsibility_loss",
]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'racbf.learn' has no attribute {name!r}")
    return getattr(import_module(f"racbf.learn.{_EXPORTS[name]}"), name)
