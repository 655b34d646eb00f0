"""The stage process's stop signals (:mod:`ahmpc.runtime.signals`), as they are: the known fault of
``docs/operations.md`` (a second signal before the first is caught raises a second interrupt)."""

from __future__ import annotations

import os
import signal
import time

import pytest

from ahmpc.runtime.signals import Interrupted, Signals, interruptible


def _wait_for_interrupt(seconds: float) -> None:
    """Sleep in small steps (the handler runs between them) for up to ``seconds``."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        time.sleep(0.01)


def test_known_fault_a_second_signal_before_the_first_is_caught_raises_again(monkeypatch):
    """Ctrl-C, then SIGTERM before the stage acknowledged the first: the second raises again,
    which inside the stage's handling of the first can cut its workers' stop short. When this
    test fails, the fault is fixed: the doc's paragraph goes, this test becomes its opposite."""
    monkeypatch.setattr(Signals, "REPEAT_S", 60.0)  # no re-delivery within the test
    with interruptible() as received:
        with pytest.raises(Interrupted) as first:
            os.kill(os.getpid(), signal.SIGINT)
            _wait_for_interrupt(5.0)
        with pytest.raises(Interrupted) as second:
            os.kill(os.getpid(), signal.SIGTERM)  # not yet acknowledged
            _wait_for_interrupt(5.0)
        received.ack()
        os.kill(os.getpid(), signal.SIGTERM)  # acknowledged: ignored
        _wait_for_interrupt(0.2)
    assert first.value.signum == signal.SIGINT and second.value.signum == signal.SIGTERM
