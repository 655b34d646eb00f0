"""The stage process's stop signals (:mod:`ahmpc.runtime.signals`): one interrupt per stop, a
swallowed interrupt re-delivered, nothing raised once the stage caught it."""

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


def test_a_second_signal_before_the_first_is_caught_raises_nothing(monkeypatch):
    """Ctrl-C, then a wrapper's SIGTERM before the stage acknowledged the first: the second would
    otherwise be raised inside the stage's handling of the first and cut its stop short."""
    monkeypatch.setattr(Signals, "REPEAT_S", 60.0)  # no re-delivery within the test
    with interruptible() as received:
        with pytest.raises(Interrupted) as first:
            os.kill(os.getpid(), signal.SIGINT)
            _wait_for_interrupt(5.0)
        os.kill(os.getpid(), signal.SIGTERM)  # not yet acknowledged
        _wait_for_interrupt(0.2)  # a raising handler would raise here
        assert not received.stopping
        received.ack()
    assert first.value.signum == signal.SIGINT and received.signum == signal.SIGINT


def test_a_swallowed_interrupt_is_delivered_again(monkeypatch):
    """An interrupt raised where Python drops it (a garbage-collector callback) comes again,
    with the first signal's number, until the stage acknowledges it."""
    monkeypatch.setattr(Signals, "REPEAT_S", 0.05)
    with interruptible() as received:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            _wait_for_interrupt(5.0)
        except Interrupted:
            pass  # dropped, as in a callback
        with pytest.raises(Interrupted) as again:
            _wait_for_interrupt(5.0)
        received.ack()
        _wait_for_interrupt(0.3)  # acknowledged: no further re-delivery
    assert again.value.signum == signal.SIGTERM


def test_signals_after_the_stop_began_are_ignored(monkeypatch):
    monkeypatch.setattr(Signals, "REPEAT_S", 60.0)
    with interruptible() as received:
        with pytest.raises(Interrupted):
            os.kill(os.getpid(), signal.SIGHUP)
            _wait_for_interrupt(5.0)
        received.ack()
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            os.kill(os.getpid(), sig)
        _wait_for_interrupt(0.2)
    assert received.signum == signal.SIGHUP


def test_the_previous_handlers_come_back():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    with interruptible():
        assert signal.getsignal(signal.SIGTERM) is not before[signal.SIGTERM]
    assert {s: signal.getsignal(s) for s in before} == before
