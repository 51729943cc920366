"""numpy and torch at a boundary: the filter computes on numpy and answers in the caller's kind.

The control layer (:mod:`racbf.control`) works on numpy arrays and accepts torch tensors too:
:func:`numpy64` turns either into float64 numpy, :func:`like` gives a result back as a tensor of
the caller's dtype and device when the caller passed one. Neither imports torch: an object can
only be a tensor when torch is already imported, so ``sys.modules`` tells. :func:`require_torch`
is the one place that turns a missing PyTorch into a one-line error.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

import numpy as np

from racbf.errors import RacbfError

if TYPE_CHECKING:
    import torch

#: what a command or function that needs torch says when it is not installed
NEEDS_TORCH = "needs PyTorch: pip install 'racbf[learn]'"
#: the top-level packages of the ``[learn]`` extra whose absence :func:`missing_torch` names
TORCH_PACKAGES = ("torch", "torchvision", "lightning", "pytorch_lightning")


def is_tensor(value: object) -> bool:
    """Whether ``value`` is a torch tensor (False whenever torch was never imported)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(value, torch.Tensor)


def numpy64(value: Any) -> np.ndarray:
    """``value`` (a numpy array, a torch tensor on any device, a number or a sequence) as a
    float64 numpy array: a view where it already is one, else a copy."""
    if is_tensor(value):
        import torch

        return value.detach().cpu().to(torch.float64).numpy()
    return np.asarray(value, dtype=np.float64)


def numpy_bool(value: Any) -> np.ndarray:
    """``value`` (bool numpy array or torch tensor) as a numpy array, its dtype kept."""
    if is_tensor(value):
        return value.detach().cpu().numpy()
    return np.asarray(value)


def like(array: np.ndarray, reference: Any) -> Any:
    """``array`` in the kind of ``reference``: a tensor of its dtype (for a floating array) and
    device when ``reference`` is a torch tensor, else ``array`` itself."""
    if not is_tensor(reference):
        return array
    import torch

    tensor = torch.from_numpy(np.ascontiguousarray(array))
    if tensor.is_floating_point():
        return tensor.to(dtype=reference.dtype, device=reference.device)
    return tensor.to(device=reference.device)


def require_torch(what: str = "this") -> Any:
    """The torch module; :class:`RacbfError` ``"<what> needs PyTorch: pip install
    'racbf[learn]'"`` when it is not installed."""
    try:
        import torch
    except ImportError as err:
        raise RacbfError(f"{what} {NEEDS_TORCH}") from err
    return torch


def missing_torch(err: BaseException) -> bool:
    """Whether ``err`` is the ImportError of a missing PyTorch (torch, torchvision or
    Lightning, which the ``[learn]`` extra installs)."""
    name = getattr(err, "name", None) or ""
    return isinstance(err, ImportError) and name.split(".")[0] in TORCH_PACKAGES


def as_torch(value: Any) -> torch.Tensor:
    """``value`` as a torch tensor (numpy arrays shared, not copied)."""
    torch = require_torch("a torch tensor")
    if isinstance(value, torch.Tensor):
        return value
    return torch.as_tensor(value)
