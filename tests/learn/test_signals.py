"""Ctrl-C and SIGTERM inside ``fit`` are acted on at the next step boundary, not inside
whatever library code the main thread happens to be running."""

from __future__ import annotations

import os
import signal
import time

import lightning as L
import pytest

from racbf.learn.signals import StepBoundarySignals
from racbf.learn.train import fit
from tests.learn.test_train import STATE_ONLY, scenes_and_rows


class Stop(BaseException):
    pass


@pytest.fixture
def raising_sigterm():
    """A SIGTERM handler that raises (the command line's does) and records where it ran."""
    ran: list[str] = []

    def handler(signum, frame):
        ran.append(frame.f_code.co_name)
        raise Stop(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    yield ran
    signal.signal(signal.SIGTERM, previous)


def test_a_signal_inside_the_block_runs_its_handler_at_the_boundary(raising_sigterm):
    handler = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Stop), StepBoundarySignals() as held:
        os.kill(os.getpid(), signal.SIGTERM)
        wait_for(lambda: held.pending is not None)
        finished = sum(range(10**5))  # would have been cut short by the handler
        assert held.pending == signal.SIGTERM and raising_sigterm == []
        held.on_train_batch_end(None)
    assert finished == sum(range(10**5))
    assert raising_sigterm == ["_at_boundary"] and held.pending is None
    assert signal.getsignal(signal.SIGTERM) is handler  # put back


def wait_for(condition, seconds=5.0):
    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_a_second_signal_runs_the_handler_at_once(raising_sigterm):
    with StepBoundarySignals() as held:
        os.kill(os.getpid(), signal.SIGTERM)
        wait_for(lambda: held.pending is not None)  # the kernel merges unhandled repeats
        with pytest.raises(Stop):
            os.kill(os.getpid(), signal.SIGTERM)
            wait_for(lambda: False)
    assert held.delivered == signal.SIGTERM and held.pending is None
    assert raising_sigterm == ["test_a_second_signal_runs_the_handler_at_once"]  # once


def test_a_signal_held_to_the_end_of_the_block_is_delivered_there(raising_sigterm):
    with pytest.raises(Stop), StepBoundarySignals() as held:
        os.kill(os.getpid(), signal.SIGTERM)
        wait_for(lambda: held.pending is not None)
    assert raising_sigterm == ["__exit__"]


def test_default_handlers_are_left_alone():
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with StepBoundarySignals():
            assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, previous)


class SignalMidStep(L.Callback):
    """Sends SIGTERM at the start of the second training batch, then keeps working."""

    def __init__(self) -> None:
        self.batches_started = 0
        self.finished_hook = False

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        self.batches_started += 1
        if self.batches_started == 2:
            os.kill(os.getpid(), signal.SIGTERM)
            self.finished_hook = sum(range(10**5)) > 0


def test_fit_stops_after_the_batch_a_signal_lands_in(raising_sigterm, tmp_path):
    scenes, rows = scenes_and_rows()
    probe = SignalMidStep()
    with pytest.raises(Stop):
        fit(scenes, rows, tmp_path / "run", STATE_ONLY, progress=False, callbacks=[probe])
    assert probe.finished_hook and probe.batches_started == 2
    assert raising_sigterm == ["_at_boundary"]
    assert not (tmp_path / "run" / "model.pt").exists()
