"""``RUN/model.pt``: the trained γ network as a tensors-only state dict.

The file is read with ``torch.load(weights_only=True)``, which cannot run code, and anything that
is not a flat ``{name: tensor}`` mapping matching the network is refused with a
:class:`RacbfError` naming the file — a model file from a stranger must never execute.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from racbf import atomic
from racbf.errors import RacbfError


def save_state_dict(model: nn.Module, path: str | Path) -> None:
    """Write ``model``'s state dict (CPU tensors only) to ``path`` atomically."""
    path = Path(path)
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    with atomic.output_file(path) as tmp:
        torch.save(state, tmp)


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """The ``{name: tensor}`` mapping in ``path`` (weights_only load; RacbfError otherwise)."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as err:
        raise RacbfError(f"{path}: model file not found") from err
    except Exception as err:  # any failure of the safe loader means "refuse"
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise RacbfError(f"{path}: not a tensors-only model file, refused ({first})") from err
    if not isinstance(state, dict) or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise RacbfError(f"{path}: not a tensors-only state dict (expected {{name: tensor}})")
    return state


def load_state_dict(model: nn.Module, path: str | Path) -> nn.Module:
    """Load ``path`` into ``model`` (keys and shapes must match exactly); returns ``model``."""
    state = read_state_dict(path)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        what = f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}"
        raise RacbfError(f"{path}: does not match the configured network ({what}; "
                         f"{len(missing)} missing, {len(extra)} unexpected tensors)")
    for name, tensor in state.items():
        if tensor.shape != expected[name].shape:
            raise RacbfError(f"{path}: tensor {name!r} has shape {tuple(tensor.shape)}, "
                             f"the configured network needs {tuple(expected[name].shape)}")
    model.load_state_dict(state)
    return model
