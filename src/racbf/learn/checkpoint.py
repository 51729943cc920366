"""``RUN/model.pt``: the trained γ network as a tensors-only state dict.

The file is read with ``torch.load(weights_only=True)``, which cannot run code, and anything that
is not a flat ``{name: tensor}`` mapping matching the network, or that holds a NaN / inf
weight, is refused with a :class:`RacbfError` naming the file — a model file from a stranger
must never execute, and a diverged one must never steer a car.

Writing is atomic and reproducible: the bytes are built in memory (``torch.save`` names the
zip archive's inner folder after the file it writes to, so saving through a temporary file name
would make every save differ), written to a temporary file beside the target, flushed to disk
with ``fsync`` and moved over the target with ``os.replace``. A full disk leaves the previous
file (or none), never a truncated one.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import TypeVar

import torch
from torch import nn

from racbf import atomic
from racbf.errors import RacbfError

M = TypeVar("M", bound=nn.Module)


def save_state_dict(model: nn.Module, path: str | Path) -> None:
    """Write ``model``'s state dict (CPU tensors only) to ``path`` atomically (see the module
    docstring); identical weights give identical bytes. Refuses non-finite weights."""
    path = Path(path)
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    bad = first_non_finite(state)
    if bad is not None:
        raise RacbfError(
            f"{path}: not written, the model has non-finite weights ({bad[1]}) in {bad[0]}"
        )
    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_durably(path, buffer.getvalue())


def write_durably(path: Path, data: bytes) -> None:
    """``data`` into ``path`` by temporary file + fsync + ``os.replace`` (+ fsync of the
    directory, so the rename itself survives a power cut); RacbfError when the disk refuses."""
    try:
        with atomic.output_file(path) as tmp, tmp.open("wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
    except OSError as err:
        raise RacbfError(
            f"{path}: could not be written ({err.strerror or err}); "
            "the previous file, if any, is unchanged"
        ) from err
    try:
        directory = os.open(path.parent, os.O_RDONLY)
    except OSError:  # platforms without directory handles: the rename is all we can do
        return
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def first_non_finite(state: dict[str, torch.Tensor]) -> tuple[str, str] | None:
    """(name, "nan" or "inf") of the first floating tensor of ``state`` with a non-finite
    value, or None."""
    for name, tensor in state.items():
        if tensor.is_floating_point() or tensor.is_complex():
            if torch.isnan(tensor).any():
                return name, "nan"
            if torch.isinf(tensor).any():
                return name, "inf"
    return None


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
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise RacbfError(f"{path}: not a tensors-only state dict (expected {{name: tensor}})")
    bad = first_non_finite(state)
    if bad is not None:
        raise RacbfError(f"{path}: model has non-finite weights ({bad[1]}) in {bad[0]}")
    return state


def load_state_dict(model: M, path: str | Path) -> M:
    """Load ``path`` into ``model`` (keys and shapes must match exactly); returns ``model``."""
    state = read_state_dict(path)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        what = f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}"
        raise RacbfError(
            f"{path}: does not match the configured network ({what}; "
            f"{len(missing)} missing, {len(extra)} unexpected tensors)"
        )
    for name, tensor in state.items():
        if tensor.shape != expected[name].shape:
            raise RacbfError(
                f"{path}: tensor {name!r} has shape {tuple(tensor.shape)}, "
                f"the configured network needs {tuple(expected[name].shape)}"
            )
    model.load_state_dict(state)
    return model
