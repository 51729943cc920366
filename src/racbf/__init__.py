"""racbf: responsibility-aware control barrier functions.

Implements Cosner, Chen, Leung, Pavone, *Learning Responsibility Allocations for Safe
Human-Robot Interaction with Applications to Autonomous Driving* (ICRA 2023).

The γ interface is importable from here (:class:`GammaModel`, :class:`FeatureSpec`,
:func:`load_gamma_model`), and so is the safety filter as a component (:class:`SafetyFilter`,
its :class:`FilterStep`, :class:`Road` and the :class:`RowSource` interface with its
:class:`StepContext` and :class:`AffineRows`); names are imported on first use, so ``import
racbf`` imports neither torch nor onnxruntime.
"""

from __future__ import annotations

from importlib import import_module

__version__ = "0.1.0"

_EXPORTS = {
    "AffineRows": "racbf.agents.row_sources",
    "FeatureSpec": "racbf.gamma",
    "FilterStep": "racbf.agents.safety",
    "GammaModel": "racbf.gamma",
    "OnnxGammaModel": "racbf.gamma",
    "Road": "racbf.agents.road",
    "RowSource": "racbf.agents.row_sources",
    "SafetyFilter": "racbf.agents.safety",
    "StepContext": "racbf.agents.row_sources",
    "load_gamma_model": "racbf.learn.deploy",
}
__all__ = [
    "AffineRows",
    "FeatureSpec",
    "FilterStep",
    "GammaModel",
    "OnnxGammaModel",
    "Road",
    "RowSource",
    "SafetyFilter",
    "StepContext",
    "__version__",
    "load_gamma_model",
]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'racbf' has no attribute {name!r}")
    return getattr(import_module(_EXPORTS[name]), name)
