"""Process trees that stop as a whole: the wrappers' child groups and the stages' parent watch.

A wrapper (``ahmpc.tools.quick``, ``ahmpc.tools.timed`` in the Makefile's recipes) runs its
command with :func:`run_group`: in a process group of its own, so that SIGINT, SIGTERM or
SIGHUP to the wrapper is forwarded to every process of the tree (``dvc``, the stage, its
workers) and the wrapper returns only once that group is gone (killed after
``grace_s`` if it did not stop by itself). The child dies with the wrapper even if the wrapper
is killed with SIGKILL (Linux ``PR_SET_PDEATHSIG``).

A stage whose parent dies (``dvc repro`` ended by a signal does not stop the command it runs)
stops as if it had received SIGTERM: :func:`stop_with_parent` (a thread that watches the
parent's pid).
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Sequence

import psutil

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
PR_SET_PDEATHSIG = 1


class Stopped(Exception):
    """A stop signal reached a wrapper; its command's whole process group was stopped."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


def set_parent_death_signal(signum: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``signum`` to this process when its parent dies (Linux only);
    whether it was set."""
    if not sys.platform.startswith("linux"):
        return False
    return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signum)) == 0


def _group_alive(pgid: int) -> bool:
    """Whether a process of group ``pgid`` still runs. A zombie does not count: an orphan that
    ended waits for its new parent to reap it, and an init that reaps late (a container's or a
    VM's agent) would keep a stopped group alive for the whole grace time."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    for proc in psutil.process_iter(["status"]):
        try:
            if os.getpgid(proc.pid) == pgid and proc.info["status"] != psutil.STATUS_ZOMBIE:
                return True
        except (ProcessLookupError, psutil.Error):
            pass
    return False


def _stop_group(pgid: int, signum: int, grace_s: float) -> None:
    """``signum`` to the group, then SIGKILL to what is left of it after ``grace_s``."""
    try:
        os.killpg(pgid, signum)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace_s
    while _group_alive(pgid) and time.monotonic() < deadline:
        time.sleep(0.05)
    if _group_alive(pgid):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def run_group(cmd: Sequence[str], *, cwd=None, env=None, grace_s: float = 20.0) -> int:
    """Run ``cmd`` in a process group of its own and return its exit status.

    SIGINT, SIGTERM or SIGHUP to this process (while ``cmd`` runs) go to the whole group
    (once: a stage counts each signal); once ``cmd`` has exited, what is left of the group
    gets the signal again and SIGKILL after ``grace_s``; then :class:`Stopped` is raised.
    The group's leader gets SIGTERM if this process dies (:func:`set_parent_death_signal`).
    """
    received: list[int] = []
    proc: subprocess.Popen | None = None
    # SIGHUP reaches the group as SIGTERM: multiprocessing's resource tracker (a child of every
    # stage with a pool) ignores SIGINT and SIGTERM but dies of SIGHUP, and its relaunch then
    # prints a traceback per semaphore of the workers
    as_sent = {signal.SIGHUP: signal.SIGTERM}

    def forward(signum, frame):
        if not received:
            received.append(signum)
            if proc is not None:
                try:
                    os.killpg(proc.pid, as_sent.get(signum, signum))
                except ProcessLookupError:
                    pass

    previous = {s: signal.signal(s, forward) for s in STOP_SIGNALS} if _main_thread() else {}
    try:
        proc = subprocess.Popen(list(cmd), cwd=cwd, env=env, process_group=0,
                                preexec_fn=set_parent_death_signal)
        if received:  # a signal arrived while the child was being started
            os.killpg(proc.pid, as_sent.get(received[0], received[0]))
        deadline = None
        while True:
            try:
                rc = proc.wait(timeout=0.2)
                break
            except subprocess.TimeoutExpired:
                if received and deadline is None:
                    deadline = time.monotonic() + grace_s
                if deadline is not None and time.monotonic() > deadline:
                    _stop_group(proc.pid, signal.SIGKILL, 0)
        if received:
            _stop_group(proc.pid, as_sent.get(received[0], received[0]), grace_s)
            raise Stopped(received[0])
        return rc
    except BaseException:
        if proc is not None and proc.poll() is None:  # an error of this process: the tree goes too
            _stop_group(proc.pid, signal.SIGTERM, grace_s)
            proc.wait()
        raise
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


_watching = False


SHELLS = frozenset({"sh", "dash", "bash", "zsh", "ksh", "mksh", "fish"})


def _shell_runner(pid: int) -> int | None:
    """The parent of ``pid`` if ``pid`` is a shell running one command (``sh -c CMD``, how
    ``dvc repro`` starts a stage; dash and others do not replace themselves with the command),
    else None."""
    try:
        proc = psutil.Process(pid)
        cmdline = proc.cmdline()
        if os.path.basename(cmdline[0]) in SHELLS and "-c" in cmdline[1:]:
            return proc.ppid()
    except (psutil.Error, IndexError):
        pass
    return None


def _ppid_of(pid: int) -> int | None:
    try:
        return psutil.Process(pid).ppid()
    except psutil.Error:
        return None


def stop_with_parent(poll_s: float = 0.5) -> None:
    """SIGTERM to this process once its parent is gone, from a daemon thread that compares the
    parent's pid with the one at the call every ``poll_s`` (an orphan is re-parented to init or a
    subreaper). A parent that is a shell running this one command (``sh -c``) outlives the one
    who started it, so then its own parent is watched too. Not the parent-death signal: that
    fires when the parent's *thread* that started this process ends, which need not be the
    parent's end."""
    global _watching
    parent = os.getppid()
    if parent == 1 or _watching:  # started by init itself: nothing to watch; or watched already
        return
    _watching = True
    grand = _shell_runner(parent)

    def alive() -> bool:
        return os.getppid() == parent and (grand is None or _ppid_of(parent) == grand)

    def watch() -> None:
        while alive():
            time.sleep(poll_s)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="ahmpc-parent-watch", daemon=True).start()
