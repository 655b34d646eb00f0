"""What the jobs of a stage did and where their time went: :data:`TALLY`, one per process.

The MPC (:meth:`ahmpc.mpc.MPC.solve`), the horizon env (one closed-loop step), the value-function
learner (a refit) and the SAC training (a gradient step) feed the tally of the process they run in.
:func:`ahmpc.runtime.pool.run_pool` empties a worker's tally before each job and returns it beside
the job's result; the stage process adds every job's tally to its own, one entry per pool
(``pools``), and :class:`ahmpc.runtime.timing.Timer` writes the sum into the stage's timing file,
where :mod:`ahmpc.runtime.floor` turns the counts into the stage's floor. Nothing of it reaches a
result: the tally only counts and reads clocks.

Counts are by horizon: ``steps`` (closed-loop steps, real or simulated, of the horizon env) per
system, ``calls`` (MPC solves asked for) and ``solves`` (solver runs: every start of a multi-start
and the fallback) per system and solver kind (``<system>/<solver>/<jit|vm>``: which benchmark
measures them); ``gradient_steps`` per ``<system>/<sac backend>``. Times are wall (``perf_counter``)
and CPU (``process_time``) seconds per part (:data:`PARTS`).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from contextlib import contextmanager
from typing import Any, Iterator

# where the time of a job is measured; the rest of a job's time is everything else it does
PARTS = ("solver_ok", "solver_failed", "fallback", "extra_starts", "refits", "sac_gradient_steps")
COUNTS = ("steps", "calls", "solves")  # by key and horizon


def empty() -> dict[str, Any]:
    """A tally with nothing in it (the JSON form every function here reads and writes)."""
    return {**{c: {} for c in COUNTS}, "gradient_steps": {}, "wall_s": dict.fromkeys(PARTS, 0.0),
            "cpu_s": dict.fromkeys(PARTS, 0.0)}


def _add_count(table: dict[str, dict[str, int]], key: str, N: int | str, n: int = 1) -> None:
    by_n = table.setdefault(key, {})
    by_n[str(N)] = by_n.get(str(N), 0) + n


def add(into: dict[str, Any], other: dict[str, Any]) -> dict[str, Any]:
    """``other``'s counts and times added to ``into`` (changed in place and returned)."""
    for c in COUNTS:
        for key, by_n in other.get(c, {}).items():
            for N, n in by_n.items():
                _add_count(into[c], key, N, n)
    for key, n in other.get("gradient_steps", {}).items():
        into["gradient_steps"][key] = into["gradient_steps"].get(key, 0) + n
    for clock in ("wall_s", "cpu_s"):
        for part, t in other.get(clock, {}).items():
            into[clock][part] = into[clock].get(part, 0.0) + t
    return into


def total(counts: dict[str, dict[str, int]]) -> int:
    return sum(sum(by_n.values()) for by_n in counts.values())


class Tally:
    """The counts and part times of the work done in this process since the last :meth:`reset`,
    and (in a stage process) the tallies of the pools' jobs, one entry per pool."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.own = empty()
        self.pools: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ fed by the work
    def step(self, system: str, N: int) -> None:
        _add_count(self.own["steps"], system, N)

    def call(self, kind: str, N: int) -> None:
        _add_count(self.own["calls"], kind, N)

    def solver_run(self, kind: str, N: int, part: str, wall: float, cpu: float) -> None:
        _add_count(self.own["solves"], kind, N)
        self._time(part, wall, cpu)

    def _time(self, part: str, wall: float, cpu: float) -> None:
        self.own["wall_s"][part] += wall
        self.own["cpu_s"][part] += cpu

    @contextmanager
    def part(self, part: str) -> Iterator[None]:
        """Time the block as ``part`` (one of :data:`PARTS`)."""
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self._time(part, time.perf_counter() - t0, time.process_time() - c0)

    def timed(self, part: str) -> Callable[[Callable], Callable]:
        """Decorator: every call of the function timed as ``part``."""
        def wrap(fn: Callable) -> Callable:
            @functools.wraps(fn)
            def inner(*args, **kwargs):
                with self.part(part):
                    return fn(*args, **kwargs)
            return inner
        return wrap

    def gradient_steps(self, train: Callable, key: str) -> Callable:
        """``train`` (an SB3/sbx model's ``train(gradient_steps, batch_size)``) timed as
        ``sac_gradient_steps``, its gradient steps counted under ``key``."""
        @functools.wraps(train)
        def inner(*args, **kwargs):
            steps = kwargs["gradient_steps"] if "gradient_steps" in kwargs else args[0]
            with self.part("sac_gradient_steps"):
                out = train(*args, **kwargs)
            counts = self.own["gradient_steps"]
            counts[key] = counts.get(key, 0) + int(steps)
            return out
        return inner

    # ------------------------------------------------------------------ jobs and pools
    def add_pool(self, label: str, jobs: int, workers: int) -> dict[str, Any]:
        """A new pool entry (filled by :meth:`add_job`, its ``wall_s`` set when the pool ends)."""
        pool = {"label": label, "jobs": jobs, "workers": max(1, min(workers, jobs)), "jobs_done": 0, "wall_s": 0.0,
                "jobs_wall_s": 0.0, "jobs_cpu_s": 0.0, "work": empty()}
        self.pools.append(pool)
        return pool

    @staticmethod
    def add_job(pool: dict[str, Any], job: dict[str, Any]) -> None:
        """One finished job's tally (:func:`job_tally`) into its ``pool``."""
        pool["jobs_done"] += 1
        pool["jobs_wall_s"] += job["wall_s_job"]
        pool["jobs_cpu_s"] += job["cpu_s_job"]
        add(pool["work"], job["work"])

    def snapshot(self) -> dict[str, Any]:
        """This process's own tally and its pools', as JSON."""
        import copy

        return {"own": copy.deepcopy(self.own), "pools": copy.deepcopy(self.pools)}


TALLY = Tally()


def job_tally(fn: Callable, *job: Any) -> tuple[Any, dict[str, Any]]:
    """``fn(*job)`` in a worker, with the tally of what it did beside its result: the worker's
    :data:`TALLY` emptied first, the job's own wall and CPU time measured."""
    TALLY.reset()
    t0, c0 = time.perf_counter(), time.process_time()
    result = fn(*job)
    return result, {"wall_s_job": time.perf_counter() - t0, "cpu_s_job": time.process_time() - c0,
                    "work": TALLY.snapshot()["own"]}
