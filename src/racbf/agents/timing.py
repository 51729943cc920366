"""Per-stage time of the closed loop, for ``bench/closed_loop.py``.

A :class:`StageTimer` is handed to :func:`racbf.sim.rollout.rollout` (and set on a policy's
``timer`` attribute); each stage ends with ``timer.lap(name)``, which adds the time since the
previous lap to that stage. Without a timer (None, the default) the loop only tests
``timer is not None`` at each stage.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class StageTimer:
    """Accumulated seconds per stage name; ``clock``: ``time.perf_counter`` (wall) or
    ``time.process_time`` (CPU)."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self.clock = clock
        self.seconds: dict[str, float] = {}
        self.steps = 0
        self._last = clock()

    def start(self) -> None:
        """Start a new lap now (what happened since the last lap is not counted)."""
        self._last = self.clock()

    def lap(self, name: str) -> None:
        """Add the time since the last lap (or :meth:`start`) to stage ``name``."""
        now = self.clock()
        self.seconds[name] = self.seconds.get(name, 0.0) + (now - self._last)
        self._last = now
