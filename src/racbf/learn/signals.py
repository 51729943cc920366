"""Ctrl-C and SIGTERM during ``trainer.fit``, acted on between steps.

A Python signal handler that raises runs between any two bytecodes of the main thread, also
inside a library's locking code: a KeyboardInterrupt or SIGTERM raised inside TensorBoard's
event-writer queue left its worker waiting on a notification that never came, and Lightning's
interrupt handling (which closes the loggers) then blocked on that worker for up to its
two-minute flush period. :class:`StepBoundarySignals` keeps the signal until the end of the
current training or validation batch, or the end of ``fit``, and only then runs the handler
that was installed before it (the command line's raises and exits 130 or 143). A second
signal of the same kind runs that handler at once, for a run that no longer reaches a step
boundary.

Only signals whose handler is a Python function are held (a default or ignored SIGTERM stays
as it was), and only in the main thread of a single-process run: handlers cannot be set from
other threads, and in a multi-process run one rank raising alone would leave the others
waiting in a collective.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any, Self

import lightning as L

HELD = (signal.SIGINT, signal.SIGTERM)


class StepBoundarySignals(L.Callback):
    """Hold SIGINT and SIGTERM inside ``with``; deliver them at the next batch end.

    ``pending``: the held signal number, or None; ``delivered``: the one last handed to the
    previous handler. Lightning's own SIGTERM notifier, registered inside ``fit``, runs beside
    the held handler (it only sets a flag). Use it both as the Trainer's callback and as the
    ``with`` block around ``fit``.
    """

    def __init__(self) -> None:
        self.pending: int | None = None
        self.delivered: int | None = None
        self._immediate = False
        self._previous: dict[int, Callable[[int, FrameType | None], Any]] = {}

    def __enter__(self) -> Self:
        if threading.current_thread() is not threading.main_thread():
            return self
        for signum in HELD:
            previous = signal.getsignal(signum)
            if callable(previous):
                self._previous[signum] = previous
                signal.signal(signum, self._hold)
        return self

    def __exit__(self, kind: type[BaseException] | None, *exc: object) -> None:
        self._restore()
        if kind is None:
            self._deliver()
        elif issubclass(kind, SystemExit) and self.delivered == signal.SIGINT:
            # Lightning ends a KeyboardInterrupt inside fit with sys.exit(1), silently
            raise KeyboardInterrupt from None

    def _hold(self, signum: int, frame: FrameType | None) -> None:
        if self.pending is None and not self._immediate:
            self.pending = signum
            return
        self.pending, self.delivered = None, signum  # asked again: no waiting any more
        self._previous[signum](signum, frame)

    def _restore(self) -> None:
        for signum, previous in self._previous.items():
            if signal.getsignal(signum) is not previous:
                signal.signal(signum, previous)

    def _deliver(self) -> None:
        """Run the previous handler of the held signal, here (a step boundary)."""
        if self.pending is None or self.pending not in self._previous:
            return
        signum, self.pending = self.pending, None
        self.delivered = signum
        self._previous[signum](signum, sys._getframe(1))

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if trainer.world_size > 1:  # every rank acts on Lightning's SIGTERM flag instead
            self._immediate = True
            self._deliver()

    def _at_boundary(self, trainer: L.Trainer) -> None:
        if self.pending is not None:
            self._deliver()

    def on_train_batch_end(self, trainer: L.Trainer, *args: Any) -> None:
        self._at_boundary(trainer)

    def on_validation_batch_end(self, trainer: L.Trainer, *args: Any) -> None:
        self._at_boundary(trainer)
