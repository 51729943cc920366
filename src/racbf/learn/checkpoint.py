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

Integrity: every save also writes ``model.pt.sha256``, the SHA-256 of the file's bytes in the
format of ``sha256sum`` (``<64 hex digits>  model.pt``), and every load (:func:`read_state_dict`,
so :func:`load_state_dict`, :class:`racbf.learn.annotate.SceneGamma` and
:func:`racbf.learn.train.evaluate_run`) hashes the bytes it parses and refuses a file that
does not match with one line naming it: a flipped byte never changes results silently. A
model written before checksums were recorded (no ``.sha256`` beside it) still loads, with a
one-line warning saying its integrity is unchecked and how to record the checksum (retrain, or
``sha256sum model.pt > model.pt.sha256`` once the file is known to be good). A model file is
at most :data:`MAX_MODEL_BYTES`.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import re
import stat
from pathlib import Path
from typing import TypeVar

import torch
from torch import nn

from racbf import atomic
from racbf.errors import RacbfError

M = TypeVar("M", bound=nn.Module)
LOG = logging.getLogger(__name__)

CHECKSUM_SUFFIX = ".sha256"
MAX_MODEL_BYTES = 2 << 30  # 2 GiB: the paper's ResNet-18 model is about 45 MB
_CHECKSUM_LINE = re.compile(r"\A([0-9a-f]{64}) [ *](\S.*)\n?\Z")


def checksum_path(path: str | Path) -> Path:
    """Where the checksum of the model file ``path`` is kept: ``<path>.sha256``."""
    path = Path(path)
    return path.with_name(path.name + CHECKSUM_SUFFIX)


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
    data = buffer.getvalue()
    write_durably(path, data)
    line = f"{hashlib.sha256(data).hexdigest()}  {path.name}\n"
    write_durably(checksum_path(path), line.encode())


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


def read_model_bytes(path: str | Path) -> bytes:
    """The bytes of the model file ``path``, checked against its ``.sha256`` (module
    docstring): RacbfError for a missing, non-regular, oversized or mismatching file, a
    warning for a file without a checksum."""
    path = Path(path)
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            raise RacbfError(f"{path}: not a regular file, not a model file")
        if info.st_size > MAX_MODEL_BYTES:
            raise RacbfError(
                f"{path}: {info.st_size} bytes, more than a model file may have ({MAX_MODEL_BYTES})"
            )
        data = path.read_bytes()
    except FileNotFoundError as err:
        raise RacbfError(f"{path}: model file not found") from err
    except OSError as err:
        raise RacbfError(f"{path}: could not be read ({err.strerror or err})") from err
    expected = _recorded_checksum(path)
    if expected is None:
        LOG.warning(
            "%s: no checksum (%s), so its integrity is not checked; retrain, or record it "
            "with `sha256sum %s > %s` once the file is known to be good",
            path,
            checksum_path(path).name,
            path.name,
            checksum_path(path).name,
        )
    elif hashlib.sha256(data).hexdigest() != expected:
        raise RacbfError(
            f"{path}: does not match its checksum in {checksum_path(path).name} (the file is "
            "corrupt or was changed after training); retrain or restore the run"
        )
    return data


def _recorded_checksum(path: Path) -> str | None:
    """The SHA-256 hex digest recorded beside ``path``, None when nothing is recorded."""
    file = checksum_path(path)
    try:
        with file.open("rb") as handle:
            head = handle.read(4097)
    except FileNotFoundError:
        return None
    except OSError as err:
        raise RacbfError(f"{file}: could not be read ({err.strerror or err})") from err
    found = _CHECKSUM_LINE.match(head.decode("utf-8", "replace")) if len(head) <= 4096 else None
    if found is None:
        raise RacbfError(f"{file}: not a checksum line (expected `<sha256>  {path.name}`)")
    return found.group(1)


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """The ``{name: tensor}`` mapping in ``path`` (checksum verified, weights_only load;
    RacbfError otherwise)."""
    data = read_model_bytes(path)
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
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
    upgrade = getattr(model, "upgrade_state", None)
    if upgrade is not None:  # tensors that weights saved before they existed lack
        state = upgrade(state)
    problem = mismatch(state, model.state_dict())
    if problem is not None:
        raise RacbfError(f"{path}: {problem}")
    model.load_state_dict(state)
    return model


def mismatch(state: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]) -> str | None:
    """Why the tensors ``state`` cannot be loaded into a network whose state dict is
    ``expected`` (names and shapes must match exactly), None when they can."""
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        what = f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}"
        return (
            f"does not match the configured network ({what}; "
            f"{len(missing)} missing, {len(extra)} unexpected tensors)"
        )
    for name, tensor in state.items():
        if not isinstance(tensor, torch.Tensor) or tensor.shape != expected[name].shape:
            shape = tuple(tensor.shape) if isinstance(tensor, torch.Tensor) else type(tensor)
            return (
                f"tensor {name!r} has shape {shape}, "
                f"the configured network needs {tuple(expected[name].shape)}"
            )
    return None
