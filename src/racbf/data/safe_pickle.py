"""Restricted unpickling: pickles of numpy arrays and builtin containers, nothing else.

``pickle.load`` runs whatever callable a file names (``os.system``, a class's ``__reduce__``),
so a downloaded dataset pickle must never meet it. :func:`load_pickle` resolves only the
globals of :data:`SAFE_GLOBALS` — numpy's array, dtype and scalar reconstruction (every pickle
protocol), a few builtin types, and harmless stand-ins for ``collections.defaultdict`` (a plain
dict) and ``_codecs.encode`` (latin-1 only) — and refuses every other global *before* anything
is called, with a one-line :class:`~racbf.errors.RacbfError` naming the file and the global.
Callers add format-specific substitutions through ``extra`` (e.g. a ``dict`` subclass read as
``dict``).

Dict, list, tuple, str, bytes, numbers, True/False/None and (protocol ≥ 4) sets have opcodes of
their own and need no global at all.
"""

from __future__ import annotations

import _compat_pickle
import io
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from racbf.errors import RacbfError

# numpy's stubs do not declare these private reconstruction helpers (they exist at runtime)
try:  # numpy ≥ 2 moved the modules; files written by numpy 1 still name numpy.core
    from numpy._core.multiarray import _reconstruct, scalar  # type: ignore[attr-defined]
    from numpy._core.numeric import _frombuffer  # type: ignore[attr-defined]
except ImportError:  # numpy < 2
    from numpy.core.multiarray import (  # type: ignore[attr-defined,no-redef]
        _reconstruct,
        scalar,
    )
    from numpy.core.numeric import _frombuffer  # type: ignore[attr-defined,no-redef]


def _latin1_bytes(text: str, encoding: str = "latin1") -> bytes:
    """Stands in for ``_codecs.encode``, which protocols 0–2 use to store bytes (e.g. array
    data) as latin-1 text; any other codec is refused."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise pickle.UnpicklingError(f"refused codec {encoding!r}")
    return text.encode("latin1")


def _plain_dict(*_args: Any) -> dict:
    """Stands in for ``collections.defaultdict(factory)``: the items still arrive (SETITEMS),
    the factory is dropped, so a missing key stays an error instead of calling anything."""
    return {}


SAFE_GLOBALS: dict[tuple[str, str], Any] = {
    **{
        (module, name): obj
        for module in ("numpy.core.multiarray", "numpy._core.multiarray")
        for name, obj in (("_reconstruct", _reconstruct), ("scalar", scalar))
    },
    # pickle protocol 5 rebuilds arrays from a buffer
    **{(f"{core}.numeric", "_frombuffer"): _frombuffer for core in ("numpy.core", "numpy._core")},
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("collections", "defaultdict"): _plain_dict,
    ("_codecs", "encode"): _latin1_bytes,
    # builtin containers pickled by reduction (protocol < 4 sets) and defaultdict factories
    **{
        ("builtins", t.__name__): t
        for t in (dict, list, tuple, set, frozenset, int, float, bool, str)
    },
}

REFUSAL = "only numpy arrays and builtin containers are allowed"


class RefusedGlobal(pickle.UnpicklingError):
    """A pickle named a global outside the allowed set (raised before anything is called)."""

    def __init__(self, module: str, name: str):
        super().__init__(f"{module}.{name}")
        self.module, self.name = module, name


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler whose ``find_class`` only returns the objects of ``allowed``."""

    def __init__(self, file: io.BufferedIOBase, allowed: Mapping[tuple[str, str], Any]):
        super().__init__(file)
        self._allowed = allowed

    def find_class(self, module: str, name: str) -> Any:
        # protocols 0–2 name Python 2 modules (__builtin__.set): read them as Python 3 does
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        try:
            return self._allowed[(module, name)]
        except KeyError:
            raise RefusedGlobal(module, name) from None


def load_pickle(path: str | Path, extra: Mapping[tuple[str, str], Any] | None = None) -> Any:
    """The object in the pickle file ``path``, loaded with :class:`RestrictedUnpickler`.

    Args:
        path: the pickle file.
        extra: more ``(module, name) -> object`` substitutions beside :data:`SAFE_GLOBALS`.

    Raises:
        RacbfError: unreadable file, a refused global, or a truncated / corrupt pickle.
    """
    allowed = {**SAFE_GLOBALS, **(extra or {})}
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise RacbfError(f"{path}: cannot read ({err.strerror or err})") from err
    if not data:
        raise RacbfError(f"{path}: empty file (not a pickle)")
    try:
        return RestrictedUnpickler(io.BytesIO(data), allowed).load()
    except RefusedGlobal as err:
        raise RacbfError(
            f"{path}: refused to load: the pickle asks for {err.module}.{err.name} ({REFUSAL})"
        ) from err
    # a truncated or corrupt stream surfaces as any of these, from pickle or from numpy
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        AttributeError,
        IndexError,
        KeyError,
        OverflowError,
        MemoryError,
        UnicodeDecodeError,
        RecursionError,
    ) as err:
        detail = " ".join(str(err).split())[:200] or type(err).__name__
        raise RacbfError(f"{path}: not a valid pickle ({detail})") from err
