"""The jobs of a stage on local processes or Ray tasks (``workers.backend`` in
``params.yaml``), interruptible: :func:`run_pool`; :func:`scratch_job` wraps a job that
reads and writes files only through scratch folders."""

from __future__ import annotations

import functools
import multiprocessing
import os
import signal
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterable

import ahmpc
from ahmpc.runtime.files import in_scratch
from ahmpc.errors import StageFailure, UserError
from ahmpc.runtime.signals import Interrupted, Signals, interruptible, pin_threads, stop_children, worker_init
from ahmpc.tally import TALLY, job_tally


def scratch_job(fn: Callable[..., Any], *args: Any) -> tuple[Any, dict[str, bytes]]:
    """A pool job: one thread, then ``fn(out, *args[:-1], inputs=...)`` in scratch folders
    (:func:`in_scratch`) with ``args[-1]`` the input files (name -> bytes). Stages pass
    ``functools.partial(scratch_job, <module-level fn>)`` to the pool (picklable for both backends)."""
    pin_threads()
    return in_scratch(fn, *args[:-1], inputs=args[-1])


def run_pool(fn: Callable, jobs: Iterable[tuple], workers: int, label: str, backend: str = "process",
             on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
    """``fn(*job)`` for every job, results in job order; ``on_done(i, result)`` runs in the stage
    process as soon as job ``i`` finishes (a resumable stage stores the job there).

    ``backend="process"``: ``workers`` local processes (one thread each), *spawned*, not forked:
    a worker starts from a fresh interpreter and imports what ``fn`` needs, so nothing of the
    stage process reaches it but the job (a fork copies its threads' locks: a stage that had
    started JAX's thread pools before its pool forked deadlocked in the workers' first JAX
    compile). ``fn`` must be importable by name (a module-level function or a
    :func:`functools.partial` of one). ``backend="ray"``: one Ray task per job (one CPU, one thread) on the
    cluster at ``RAY_ADDRESS`` or a local Ray instance of ``workers`` CPUs. On SIGINT, SIGTERM
    or SIGHUP the queued jobs are cancelled, the running ones stopped and :class:`Interrupted`
    raised within seconds. Any other failure, a job's exception, a worker that died (killed, out
    of memory, ended by the solve watchdog of :mod:`ahmpc.mpc.buffered`) or an error of the stage
    process (``on_done`` on a full disk), does the same and raises
    :class:`~ahmpc.errors.StageFailure` with one line saying what failed; a job's
    :class:`~ahmpc.errors.UserError` (a bad or missing input) is raised as it is, so the stage
    ends in the user's one line naming the file (exit status 2). Jobs that finished before are
    stored by then (``on_done``).

    Every job returns the tally of its work (:mod:`ahmpc.tally`) beside its result; the
    tallies of the finished jobs are added to the stage process's :data:`~ahmpc.tally.TALLY`
    (one entry for this pool) as they arrive, before ``on_done``.
    """
    jobs = list(jobs)
    if backend not in ("process", "ray"):
        raise ValueError(f"unknown backend {backend!r}; expected 'process' or 'ray'")
    if not jobs:
        return []
    pool = TALLY.add_pool(label, len(jobs), workers)
    user_done = on_done or (lambda i, result: None)

    def done(i: int, tallied: tuple[Any, dict]) -> None:
        TALLY.add_job(pool, tallied[1])
        user_done(i, tallied[0])

    t0 = time.perf_counter()
    try:
        run = _run_ray if backend == "ray" else _run_processes
        return [result for result, _ in run(functools.partial(job_tally, fn), jobs, workers, label, done)]
    finally:
        pool["wall_s"] = time.perf_counter() - t0


def _run_processes(fn: Callable, jobs: list[tuple], workers: int, label: str,
                   on_done: Callable[[int, Any], None]) -> list[Any]:
    t0 = time.perf_counter()
    # jobs always run in worker processes, also with one worker: the stage process only waits
    # and stores, so a signal reaches it in Python code (raised inside a C extension such as
    # a CasADi call it would become a SystemError) and stopping the workers stops the work
    results: dict[int, Any] = {}
    with interruptible() as received:
        pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs))), initializer=worker_init,
                                   initargs=(os.getpid(),), mp_context=multiprocessing.get_context("spawn"))
        try:
            futures = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                failed = None
                for fut in sorted(finished, key=futures.__getitem__):
                    if fut.cancelled():
                        continue
                    if fut.exception() is not None:
                        failed = failed or fut
                        continue
                    i = futures[fut]
                    results[i] = fut.result()
                    on_done(i, results[i])  # kept before the failure of another job is raised
                    print(f"[{label}] {len(results)}/{len(jobs)} done ({time.perf_counter() - t0:.0f} s)", flush=True)
                if failed is not None and isinstance(failed.exception(), UserError):
                    raise failed.exception()  # a bad or missing input: the user's one line, not a job failure
                if failed is not None:
                    raise StageFailure(f"[{label}] {_job_failure(futures[failed], len(jobs), failed.exception(), pool)}; "
                                       f"{_kept(results, jobs)}")
        except BaseException as exc:  # an interrupt, a job's failure, or an error of this process (ENOSPC)
            received.ack()
            _stop_pool(pool)
            if isinstance(exc, (KeyboardInterrupt, StageFailure, UserError)):
                raise
            if isinstance(exc, Exception):
                raise StageFailure(f"[{label}] stopped by an error of the stage process ({_describe(exc)}); "
                                   f"{_kept(results, jobs)}") from exc
            raise
        pool.shutdown(wait=True)
    return [results[i] for i in range(len(jobs))]


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:200] if text else ''}".rstrip(": ")


def _kept(results: dict, jobs: list) -> str:
    return (f"queued jobs cancelled, workers stopped; {len(results)} of {len(jobs)} jobs finished "
            "(a resumable stage keeps them for a rerun)")


def _job_failure(i: int, n: int, exc: BaseException, pool: ProcessPoolExecutor) -> str:
    """What ended job ``i``: its exception, or the exit codes of the worker processes if one of
    them died (killed, out of memory, ended by the solve watchdog)."""
    from concurrent.futures.process import BrokenProcessPool

    if isinstance(exc, BrokenProcessPool):
        codes = sorted({p.exitcode for p in (getattr(pool, "_processes", None) or {}).values()
                        if p.exitcode not in (None, 0)})
        died = ", ".join(signal.Signals(-c).name if c < 0 else f"exit status {c}" for c in codes) or "cause unknown"
        return f"a worker process died ({died}) while job {i + 1} of {n} was queued or running"
    return f"job {i + 1} of {n} failed ({_describe(exc)})"


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel the queued jobs and end the workers now (ignoring further signals meanwhile)."""
    pool.shutdown(wait=False, cancel_futures=True)
    stop_children()


def _ray_task(fn: Callable, job: tuple) -> Any:
    pin_threads()
    return fn(*job)


def _run_ray(fn: Callable, jobs: list[tuple], workers: int, label: str,
             on_done: Callable[[int, Any], None]) -> list[Any]:
    """Every job a Ray task; connects to ``RAY_ADDRESS`` or starts a local instance for this call."""
    import ray

    started = not ray.is_initialized()
    if started:
        address = os.environ.get("RAY_ADDRESS")
        ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                 log_to_driver=True, configure_logging=False)
    # thread and SIMD variables in the task's environment before its first import (the SIMD
    # ones as this process has them, ahmpc.pin_simd); code is imported by name on the node (the
    # package must be installed there, docs/cluster.md)
    env = {"env_vars": {**{v: "1" for v in ahmpc.THREAD_VARS},
                        **{v: os.environ[v] for v in ahmpc.SIMD_VARS if v in os.environ}}}
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_task).options(runtime_env=env)
    t0 = time.perf_counter()
    refs: list = []
    results: dict[int, Any] = {}
    received = Signals()
    try:
        with interruptible() as received:
            refs = [task.remote(fn, job) for job in jobs]
            index = {ref: i for i, ref in enumerate(refs)}
            pending = list(refs)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                try:
                    results[index[ready[0]]] = ray.get(ready[0])
                except ray.exceptions.RayError as exc:  # the task's exception, or its worker died
                    cause = exc.as_instanceof_cause() if isinstance(exc, ray.exceptions.RayTaskError) else exc
                    raise StageFailure(f"[{label}] job {index[ready[0]] + 1} of {len(jobs)} failed "
                                       f"({_describe(cause)}); {_kept(results, jobs)}") from None
                on_done(index[ready[0]], results[index[ready[0]]])
                print(f"[{label}] {len(results)}/{len(jobs)} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    except KeyboardInterrupt as exc:  # Ray's wait turns our Interrupted into a plain KeyboardInterrupt
        received.ack()
        for ref in refs:
            ray.cancel(ref, force=True)
        raise Interrupted(getattr(exc, "signum", None) or received.signum or signal.SIGINT) from None
    except Exception as exc:  # a job's failure, or an error of the stage process (ENOSPC)
        received.ack()
        for ref in refs:
            ray.cancel(ref, force=True)
        if isinstance(exc, StageFailure):
            raise
        raise StageFailure(f"[{label}] stopped by an error of the stage process ({_describe(exc)}); "
                           f"{_kept(results, jobs)}") from exc
    finally:
        if started:
            ray.shutdown()
    return [results[i] for i in range(len(jobs))]

