"""Signals while a stage's jobs run: SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` in the stage
process (:func:`interruptible`); pool workers ignore Ctrl-C, die with their parent and run one
thread (:func:`worker_init`); :func:`stop_children` ends them."""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
import _thread
from typing import Iterator

import ahmpc
from ahmpc.supervise import STOP_SIGNALS


class Interrupted(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP reached a stage; queued jobs are cancelled and workers stopped."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def pin_threads() -> None:
    """One thread in this job's process (the single place is :func:`ahmpc.pin_threads`)."""
    ahmpc.pin_threads(force=True)


class Signals:
    """The signal an :func:`interruptible` block received, and its re-delivery.

    Python runs a signal handler at the next bytecode of the main thread, which may be
    inside a garbage-collector callback (JAX registers one) where a raised exception is
    printed and dropped. So once a signal came, a helper thread re-delivers it every
    ``REPEAT_S`` (``_thread.interrupt_main``) until :meth:`ack` says the stage caught it.
    Only the first signal and its re-deliveries raise: a second signal that comes before the
    stage has caught the first (a wrapper's SIGTERM a millisecond after Ctrl-C reached the
    group) is dropped, so that it cannot interrupt the stop the first one began.
    """

    REPEAT_S = 0.5

    def __init__(self) -> None:
        self.signum: int | None = None
        self._caught = threading.Event()
        self._lock = threading.Lock()
        self._redelivery = False  # set by the helper thread just before it re-delivers

    def received(self, signum: int) -> bool:
        """Whether the handler, called for ``signum``, raises: at the first signal and at each
        re-delivery of it. Runs in the handler, so it takes no lock (the main thread may hold
        it when the signal comes)."""
        if self.signum is None:
            self.signum = signum
            threading.Thread(target=self._repeat, daemon=True).start()
            return True
        if self._redelivery:
            self._redelivery = False
            return True
        return False

    def _repeat(self) -> None:
        while not self._caught.wait(self.REPEAT_S):
            with self._lock:
                if not self._caught.is_set():
                    self._redelivery = True
                    _thread.interrupt_main(self.signum)

    def ack(self) -> None:
        """The stage caught the interrupt (or stops for another reason): stop re-delivering it,
        and ignore every later signal while it stops its workers."""
        with self._lock:
            self._caught.set()

    @property
    def stopping(self) -> bool:
        return self._caught.is_set()


@contextlib.contextmanager
def interruptible() -> Iterator[Signals]:
    """SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` in the stage process while jobs run
    (once: a signal after the first, say Ctrl-C followed by a wrapper's SIGTERM, must not cut
    short the stopping of the workers; :class:`Signals`)."""
    received = Signals()

    def handler(signum, frame):
        if received.stopping or not received.received(signum):
            return
        raise Interrupted(received.signum)

    if multiprocessing.current_process().name != "MainProcess" or not _in_main_thread():
        yield received
        return
    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield received
    finally:
        received.ack()
        for s, h in previous.items():
            signal.signal(s, h)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def worker_init(parent: int) -> None:
    """Pool worker: the stage process handles Ctrl-C (it stops the workers), SIGTERM kills, the
    worker dies with its parent (Linux ``PR_SET_PDEATHSIG``), one thread."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)
    pin_threads()


def stop_children(grace_s: float = 3.0) -> None:
    """Terminate every worker process of this process, then kill those still alive."""
    children = multiprocessing.active_children()
    for p in children:
        p.terminate()
    deadline = time.monotonic() + grace_s
    for p in children:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)

