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
- **Delete only what racbf made.** A staging folder (``.<name>.<token>.partial``, the output
  is built inside it) and a set-aside folder (``.<name>.<token>.old``, the replaced output
  moved inside it) hold a marker file, :data:`STAGING_MARKER`, written when the folder is
  made, with the random ``token`` of its name and the pid and host of its maker. A run's
  clean-up removes such a folder that a killed run left only when its marker is there, matches
  its name, and names a process of this host that has ended; a user's folder of the same name
  is never touched.
- **A symbolic link is followed.** An ``--out`` that is a link to a folder (or a file) has
  its target replaced, the link kept; a link to nothing is refused.

Files are written next to their target and moved into place with ``os.replace``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import glob
import json
import os
import secrets
import shutil
import socket
import stat
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, overload

import numpy as np

from racbf.errors import RacbfError

PathLike = str | os.PathLike

STAGING_MARKER = ".racbf-staging"  # in every folder racbf makes beside an output (module doc)
MARKER_MAX_BYTES = 4096  # a longer file is not a marker racbf wrote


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


def real_target(path: PathLike, option: str = "--out") -> Path:
    """``path``, or the file or folder the symbolic link ``path`` points to (the policy above).

    Raises:
        RacbfError: ``path`` is a link to nothing (or a loop of links).
    """
    path = Path(path)
    if not path.is_symlink():
        return path
    target = Path(os.path.realpath(path))
    if not target.exists():
        raise RacbfError(f"{option} {path}: is a symbolic link to {target}, which does not exist")
    return target


def _creatable_parent(path: Path, option: str) -> None:
    if not path.parent.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RacbfError(
                f"{option} {path}: cannot create its parent folder ({err.strerror or err})"
            ) from err


def check_output(
    path: PathLike,
    *,
    overwrite: bool = False,
    inputs: Iterable[PathLike | None] = (),
    option: str = "--out",
) -> Path:
    """Check ``path`` may receive a run's output folder (the policy above); nothing is written.
    Returns the folder to replace: ``path``, or the one the link ``path`` points to.

    Raises:
        RacbfError: ``path`` is a file or a link to nothing, is not empty without
            ``overwrite``, or (with ``overwrite``) is or holds one of ``inputs``.
    """
    path = real_target(path, option)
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
    _creatable_parent(path, option)
    return path


def check_output_file(
    path: PathLike,
    *,
    overwrite: bool = False,
    inputs: Iterable[PathLike | None] = (),
    option: str = "--out",
) -> Path:
    """Check ``path`` may receive a run's output file (the policy above); nothing is written.
    Returns the file to replace: ``path``, or the one the link ``path`` points to.

    Raises:
        RacbfError: ``path`` is a folder, not a regular file (a device, a FIFO) or a link to
            nothing, exists without ``overwrite``, or (with ``overwrite``) is one of
            ``inputs`` or lies inside one of them.
    """
    given = Path(path)
    path = real_target(given, option)
    if path.is_dir():
        raise RacbfError(f"{option} {given}: is a folder, expected a file")
    if path.exists():
        if not path.is_file():
            raise RacbfError(f"{option} {given}: exists and is not a regular file")
        if not overwrite:
            raise RacbfError(f"{option} {given}: exists (pass --overwrite to replace it)")
        for item in inputs:
            if item is not None and _is_within(path, Path(item)):
                raise RacbfError(
                    f"{option} {given}: is the input {item} or inside it; --overwrite never "
                    "replaces an input"
                )
    _creatable_parent(path, option)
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
def _marked_dir(path: Path, kind: str) -> Iterator[Path]:
    """A fresh hidden folder ``.<name>.<token>.<kind>`` beside ``path`` that holds its marker
    (module docstring), removed with what it holds on exit."""
    token = secrets.token_hex(8)
    folder = path.with_name(f".{path.name}.{token}.{kind}")
    folder.mkdir()
    try:
        marker = json.dumps({"token": token, "pid": os.getpid(), "host": socket.gethostname()})
        (folder / STAGING_MARKER).write_text(marker, encoding="utf-8")
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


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
    ``path`` is left exactly as it was. A link ``path`` keeps pointing to the new folder.
    """
    inputs = list(inputs)
    path = check_output(path, overwrite=overwrite, inputs=inputs, option=option)
    with lock(path, option):
        _remove_stale_siblings(path)
        with _marked_dir(path, "partial") as staging:
            tmp = staging / path.name
            tmp.mkdir()
            yield tmp
            _publish(path, tmp, overwrite, inputs, option)


@contextlib.contextmanager
def set_aside(path: PathLike) -> Iterator[None]:
    """Move the existing ``path`` into a marked ``.old`` folder beside it for the block: the
    block then writes a new ``path``; on failure that is removed and the old one moved back, on
    success the old one is removed. A killed run's set-aside is cleaned by the next run
    (:func:`remove_stale_siblings`), never a user's folder."""
    path = Path(path)
    with _marked_dir(path, "old") as aside:
        path.rename(aside / path.name)
        try:
            yield
        except BaseException:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            (aside / path.name).rename(path)
            raise


def remove_stale_siblings(path: PathLike) -> None:
    """The staging and set-aside folders that killed runs left beside ``path`` (call under
    ``path``'s :func:`lock`)."""
    _remove_stale_siblings(Path(path))


def _remove_stale_siblings(path: Path) -> None:
    """The staging (``.partial``) and set-aside (``.old``) folders that a killed run left
    beside ``path`` (module docstring); under the lock nobody else is writing them."""
    prefix = f".{path.name}."
    for kind in ("partial", "old"):
        for folder in path.parent.glob(f"{glob.escape(prefix)}*.{kind}"):
            token = folder.name[len(prefix) : -len(kind) - 1]
            if _left_by_an_ended_run(folder, token):
                shutil.rmtree(folder, ignore_errors=True)


def _left_by_an_ended_run(folder: Path, token: str) -> bool:
    """Whether ``folder`` (not a link) holds the marker racbf wrote when it made it with
    ``token``, and the process that made it has ended. The marker is read without following
    a link or blocking (a FIFO), at most :data:`MARKER_MAX_BYTES`."""
    try:
        if not stat.S_ISDIR(folder.lstat().st_mode):
            return False
        fd = os.open(folder / STAGING_MARKER, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                return False
            raw = os.read(fd, MARKER_MAX_BYTES + 1)
        finally:
            os.close(fd)
        marker = json.loads(raw) if len(raw) <= MARKER_MAX_BYTES else None
    except (OSError, ValueError):
        return False
    if not isinstance(marker, dict) or marker.get("token") != token:
        return False
    if marker.get("host") != socket.gethostname():  # its pid means nothing here
        return False
    pid = marker.get("pid")
    return type(pid) is int and pid > 0 and not _alive(pid)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists (a reused pid counts: then nothing is removed)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's
        return True
    return True


def _publish(path: Path, tmp: Path, overwrite: bool, inputs: list, option: str) -> None:
    """Rename ``tmp`` to ``path``; an existing ``path`` is set aside first, then removed."""
    check_output(path, overwrite=overwrite, inputs=inputs, option=option)
    if not path.exists():
        tmp.rename(path)
        return
    with _marked_dir(path, "old") as aside:
        path.rename(aside / path.name)
        try:
            tmp.rename(path)
        except BaseException:
            (aside / path.name).rename(path)
            raise
