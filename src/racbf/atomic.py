"""The one output policy of every racbf command: nothing half-written, nothing of the user's lost.

- **Refuse, don't replace.** An ``--out`` folder that exists and is not empty is refused unless
  ``overwrite`` is set; a file where a folder is expected (or the reverse) is refused.
- **Never delete inputs.** ``overwrite`` never removes a folder that is, or holds, an input of
  the run (``--model``, ``--data``, ``--path``).
- **One writer at a time.** A run holds an exclusive lock (``fcntl.flock`` on a hidden
  ``.<name>.lock`` beside the output) from its checks to its end, so of two concurrent runs into
  the same ``--out`` the later fails at once; the lock dies with its process.
- **Validate, then write.** :func:`output_dir` checks and locks when entered, before any work;
  outputs are built in a hidden sibling folder and renamed into place only when complete.

Files are written next to their target and moved into place with ``os.replace``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import json
import os
import shutil
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, overload

import numpy as np

from racbf.errors import RacbfError

PathLike = str | os.PathLike


def write_text(path: PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    with output_file(path) as tmp, open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    return Path(path)


@overload
def json_safe(obj: dict) -> dict[str, Any]: ...
@overload
def json_safe(obj: object) -> object: ...
def json_safe(obj: object) -> object:
    """A copy for JSON: NaN/inf floats as None, numpy scalars and arrays as Python values,
    tuples as lists, paths as strings, dataclasses as mappings, mapping keys as strings."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return json_safe(dataclasses.asdict(obj))
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def write_json(path: PathLike, obj: object, indent: int = 2) -> Path:
    """Write ``obj`` as JSON atomically (through :func:`json_safe`: no NaN ever reaches disk)."""
    return write_text(path, json.dumps(json_safe(obj), indent=indent, allow_nan=False) + "\n")


@contextlib.contextmanager
def output_file(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` that replaces it only if the block succeeds."""
    path = Path(path)
    if path.is_dir():
        raise RacbfError(f"{path}: is a folder, expected a file")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _is_within(inner: Path, outer: Path) -> bool:
    try:
        inner.resolve().relative_to(outer.resolve())
    except ValueError:
        return False
    return True


def check_output(
    path: PathLike,
    *,
    overwrite: bool = False,
    inputs: Iterable[PathLike | None] = (),
    option: str = "--out",
) -> Path:
    """Check ``path`` may receive a run's output folder (the policy above); nothing is written.

    Raises:
        RacbfError: ``path`` is a file, is not empty without ``overwrite``, or (with
            ``overwrite``) is or holds one of ``inputs``.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RacbfError(f"{option} {path}: is a file, expected a folder")
    if path.is_dir() and any(path.iterdir()):
        if not overwrite:
            raise RacbfError(
                f"{option} {path}: exists and is not empty (pass --overwrite to replace it)"
            )
        for item in inputs:
            if item is not None and _is_within(Path(item), path):
                raise RacbfError(
                    f"{option} {path}: holds the input {item}; --overwrite never deletes an input"
                )
    if not path.parent.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RacbfError(
                f"{option} {path}: cannot create its parent folder ({err.strerror or err})"
            ) from err
    return path


@contextlib.contextmanager
def lock(path: PathLike, option: str = "--out") -> Iterator[None]:
    """Hold the exclusive lock of output ``path`` for the block (see the module docstring)."""
    path = Path(path)
    lock_path = path.with_name(f".{path.name}.lock")
    try:
        fd = os.open(lock_path, os.O_CREAT | os.O_RDWR, 0o644)
    except OSError as err:
        raise RacbfError(f"{option} {path}: cannot write there ({err.strerror or err})") from err
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise RacbfError(f"{option} {path}: another racbf run is writing there") from None
            raise
        try:
            yield
        finally:
            lock_path.unlink(missing_ok=True)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@contextlib.contextmanager
def _sibling_dir(path: Path) -> Iterator[Path]:
    """A fresh hidden directory beside ``path``, removed on exit unless moved away by then."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.partial")
    tmp.mkdir()
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def output_dir(
    path: PathLike,
    *,
    overwrite: bool = False,
    inputs: Iterable[PathLike | None] = (),
    option: str = "--out",
) -> Iterator[Path]:
    """Claim output folder ``path`` and yield a staging folder that becomes it on success.

    Entering checks the policy (:func:`check_output`) and takes the lock before the block runs;
    on success an empty or (with ``overwrite``) existing ``path`` is replaced, on failure
    ``path`` is left exactly as it was.
    """
    path = Path(path)
    inputs = list(inputs)
    check_output(path, overwrite=overwrite, inputs=inputs, option=option)
    with lock(path, option):
        _remove_stale_siblings(path)
        with _sibling_dir(path) as tmp:
            yield tmp
            _publish(path, tmp, overwrite, inputs, option)


def _remove_stale_siblings(path: Path) -> None:
    """Staging (``.partial``) and replaced (``.old``) folders a killed run left beside ``path``:
    under the lock nobody else is writing them."""
    for pattern in (f".{path.name}.*.partial", f".{path.name}.*.old"):
        for stale in path.parent.glob(pattern):
            shutil.rmtree(stale, ignore_errors=True)


def _publish(path: Path, tmp: Path, overwrite: bool, inputs: list, option: str) -> None:
    check_output(path, overwrite=overwrite, inputs=inputs, option=option)
    old = None
    if path.exists():
        old = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.old")
        path.rename(old)
    tmp.rename(path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
