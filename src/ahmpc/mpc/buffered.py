"""An ``nlpsol`` evaluated through CasADi's ``FunctionBuffer``: numpy in, numpy out, no conversion.

Calling a CasADi ``Function`` from Python with numpy arrays converts every argument to a
``DM`` and every result back; for an MPC that is most of the call at small horizons
(measured on the cart-pendulum: about 45-80 us per argument, 0.3-0.4 ms per solve with its
eight inputs, against a 0.3 ms solve at N = 5 with compiled functions). ``Function.buffer()``
evaluates the same function on caller-owned contiguous arrays instead. The NLP, the solver,
its memory and therefore its iterates are the same: solutions agree bit for bit with the
dict call (``tests/test_mpc.py``).

A solve that runs past ``hard_limit_s`` (the MPC passes twice ``mpc.<system>.max_wall_time_s``)
ends its process with one line on stderr: IPOPT stops itself at the limit (a failed solve), but
fatrop has no time option and cannot be interrupted from Python inside the call, so a solve
that never returns would hang its stage for ever; a pool sees the ended worker and stops the
stage (:func:`ahmpc.stages.common.run_pool`).

Differences to ``Function.stats()`` handled here: the buffer's memory keeps cumulative
per-function counters and times (``n_call_*``, ``t_wall_*``) and does not set
``t_wall_total``; :meth:`BufferedSolver.stats` returns the per-solve differences and the
measured wall time of the evaluation as ``t_wall_total``.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Any

import casadi as ca
import numpy as np

from ahmpc.systems.numeric import bound_buffer

_CUMULATIVE = ("n_call_", "t_wall_", "t_proc_")


class _Watchdog:
    """One thread per process that ends the process when a solve outlives its hard limit."""

    POLL_S = 1.0

    def __init__(self) -> None:
        self.solve: tuple[float, float, str] | None = None  # (started, hard limit, name) of the running solve
        self._thread: threading.Thread | None = None

    def start(self, limit_s: float, name: str) -> None:
        self.solve = (time.monotonic(), limit_s, name)
        if self._thread is None or not self._thread.is_alive():
            self._thread = threading.Thread(target=self._watch, name="ahmpc-solve-watchdog", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self.solve = None

    def _watch(self) -> None:
        while True:
            time.sleep(self.POLL_S)
            solve = self.solve
            if solve is not None and time.monotonic() - solve[0] > solve[1]:
                print(f"error: the solve of {solve[2]} ran for more than {solve[1]:g} s (twice its "
                      "max_wall_time_s) without returning; this process (pid "
                      f"{os.getpid()}) is ended", file=sys.stderr, flush=True)
                os._exit(70)


_WATCHDOG = _Watchdog()


class BufferedSolver:
    """``solver(x0, p, lam_x0, lam_g0)`` with the bounds fixed at construction.

    Args:
        function: an ``nlpsol`` (inputs ``x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0``).
        lbx, ubx, lbg, ubg: the bounds, constant for this NLP.
        hard_limit_s: wall time after which a solve that has not returned ends the process
            (``None``: no limit).
        label: what the line of an ended process calls the solve (default: the function's name).
    """

    def __init__(self, function: ca.Function, lbx: np.ndarray, ubx: np.ndarray, lbg: np.ndarray, ubg: np.ndarray,
                 hard_limit_s: float | None = None, label: str | None = None):
        self.function = function
        self.hard_limit_s, self.label = hard_limit_s, label or function.name()
        self._buffer, self._evaluate, self._in, self._out = bound_buffer(function)
        for name, value in (("lbx", lbx), ("ubx", ubx), ("lbg", lbg), ("ubg", ubg)):
            self._set(name, value)
        self._totals: dict[str, float] = {}  # the memory is fresh: its counters start at zero
        self._stats: dict[str, Any] = {}

    def __reduce__(self):
        """Copies and pickles rebuild the buffer around (a copy of) the function."""
        return BufferedSolver, (self.function, *(self._in[k].copy() for k in ("lbx", "ubx", "lbg", "ubg")),
                                self.hard_limit_s, self.label)

    def _set(self, name: str, value: np.ndarray) -> None:
        target = self._in[name]
        value = np.asarray(value, dtype=float).ravel()
        if value.shape != target.shape:
            raise ValueError(f"{self.function.name()}: {name} has {value.size} entries, the NLP needs {target.size}")
        target[:] = value

    @staticmethod
    def _cumulative(stats: dict) -> dict[str, float]:
        return {k: v for k, v in stats.items() if k.startswith(_CUMULATIVE) and not k.endswith("_total")}

    def __call__(self, x0: np.ndarray, p: np.ndarray, lam_x0: np.ndarray, lam_g0: np.ndarray) -> dict[str, np.ndarray]:
        """Solve; returns copies of ``x, f, g, lam_x, lam_g, lam_p`` (``f`` a float)."""
        for name, value in (("x0", x0), ("p", p), ("lam_x0", lam_x0), ("lam_g0", lam_g0)):
            self._set(name, value)
        if self.hard_limit_s is not None:
            _WATCHDOG.start(self.hard_limit_s, self.label)
        t0 = time.perf_counter()
        try:
            self._evaluate()
        finally:
            _WATCHDOG.stop()
        elapsed = time.perf_counter() - t0
        stats = self._buffer.stats()
        totals = self._cumulative(stats)
        per_solve = {k: v - self._totals.get(k, 0) for k, v in totals.items()}
        self._totals = totals
        self._stats = {**stats, **per_solve, "t_wall_total": elapsed}
        out = {k: v.copy() for k, v in self._out.items()}
        out["f"] = float(out["f"][0])
        return out

    def stats(self) -> dict[str, Any]:
        """Statistics of the last solve (per-solve counters and times, see module doc)."""
        return self._stats
