"""Atomic outputs: a failed run leaves nothing half-written.

Files are written next to their target and moved into place with ``os.replace``; output
directories are built as a hidden sibling and renamed into place when complete
(:func:`output_dir` replaces the whole directory, :func:`files_into` adds files to it).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with output_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


@contextlib.contextmanager
def output_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` that replaces it only if the block succeeds."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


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
def output_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` only if the block succeeds.

    An existing ``path`` is replaced (moved aside first, deleted after the swap).
    """
    path = Path(path)
    with _sibling_dir(path) as tmp:
        yield tmp
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.old")
            path.rename(old)
        tmp.rename(path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def files_into(path: str | Path) -> Iterator[Path]:
    """Yield a temporary directory whose files move into directory ``path`` only if the block
    succeeds: by one rename when ``path`` is new, else file by file (``os.replace``), keeping
    the other files already in ``path``."""
    path = Path(path)
    with _sibling_dir(path) as tmp:
        yield tmp
        if not path.exists():
            os.replace(tmp, path)
        else:
            for item in sorted(tmp.iterdir()):
                os.replace(item, path / item.name)
