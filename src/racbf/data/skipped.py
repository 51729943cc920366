"""Folder runs: a recording of a folder that cannot be read is skipped, and counted.

Every source reads a folder of recordings (files or logs) through :func:`load_each`, and the
commands that go through a folder recording by recording (``racbf evaluate``, ``racbf data
prepare``) through :func:`skip`: a recording that raises a :class:`RacbfError` is reported in one
warning line naming it (this module's logger :data:`LOG`, ``"<error> (file skipped)"``) and
skipped; a folder fails only when none of its recordings is usable, and a recording given
directly fails as before. The commands (``racbf responsibility``, ``racbf evaluate``, ``racbf data
prepare``) count what was skipped with :func:`counting` and, once their outputs are written,
exit non-zero saying how many (:meth:`Skipped.check`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from racbf.errors import RacbfError

LOG = logging.getLogger(__name__)
Item = TypeVar("Item")
Loaded = TypeVar("Loaded")


@dataclass
class Skipped:
    """The recordings skipped while it was :func:`counting`: one error message each."""

    messages: list[str] = field(default_factory=list)

    def check(self) -> None:
        """Raise a RacbfError saying how many recordings were skipped, if any."""
        if self.messages:
            raise RacbfError(
                f"{len(self.messages)} recording(s) could not be read and were skipped (each "
                f"named above); the outputs hold the others"
            )


_COUNTERS: ContextVar[tuple[Skipped, ...]] = ContextVar("racbf_skipped", default=())


@contextmanager
def counting() -> Iterator[Skipped]:
    """Count every recording :func:`skip`'ped inside the ``with`` block."""
    skipped = Skipped()
    token = _COUNTERS.set((*_COUNTERS.get(), skipped))
    try:
        yield skipped
    finally:
        _COUNTERS.reset(token)


def skip(message: str) -> None:
    """Report a skipped recording (``message``: its one-line error, naming it)."""
    LOG.warning("%s (file skipped)", message)
    for counter in _COUNTERS.get():
        counter.messages.append(message)


def load_each(
    path: str | Path | None,
    items: Sequence[Item],
    load_one: Callable[[Item], Sequence[Loaded]],
    what: str,
) -> list[Loaded]:
    """``load_one(item)`` of every item (recording) of ``path``, concatenated.

    When ``path`` is a folder of several items, an item whose ``load_one`` raises a RacbfError
    is :func:`skip`'ped; otherwise (a recording given directly, or a folder of one) the error
    propagates.

    Raises:
        RacbfError: ``path`` is a folder and no item loads (``what`` names the items, e.g.
            ``".xml file(s)"``).
    """
    if path is None or not Path(path).is_dir() or len(items) == 1:
        # a recording given directly, or a folder that is one recording (a log's folder):
        # its own error is the message
        return [x for item in items for x in load_one(item)]
    out: list[Loaded] = []
    usable = 0
    for item in items:
        try:
            out += load_one(item)
        except RacbfError as err:
            skip(str(err))
        else:
            usable += 1
    if not usable:
        raise RacbfError(f"{path}: none of its {len(items)} {what} is a usable scenario")
    return out
