"""Helpers shared by the stage CLIs.

* arguments and config: :func:`parser`, :func:`load`, :func:`cli` (user errors end in one
  line on stderr naming the file and key, exit status 2; an interrupt exits 128 + signal);
* :class:`InputError`, raised by the input checks of ``ahmpc.stages.inputs``;
* atomic outputs: :func:`write_json`, :func:`atomic_file`, :func:`replace_dir`;
* resumable many-job stages: :class:`Partial` (the ``<out>.partial`` folder keeps finished
  jobs while :func:`fingerprint` of config, inputs and code is unchanged), :func:`in_scratch`
  (a job writes into a private folder and returns its files, so it may run on any node);
* :func:`run_pool`: the jobs of a stage on local processes or Ray tasks
  (``workers.backend`` in ``params.yaml``), interruptible;
* provenance and :class:`Timer` (``reports/timings/<stage>.json``).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import datetime
import hashlib
import json
import multiprocessing
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import _thread
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import ahmpc
from ahmpc.config import PARAMS_FILE, SYSTEMS, Config, load_config, to_dict
from ahmpc.errors import UserError


class InputError(UserError):
    """A missing or malformed input of a stage (test set, value function, model); the message
    names the file and, where one is at fault, the field."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM reached a stage; queued jobs are cancelled and workers stopped."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def pin_threads() -> None:
    """One thread in this job's process (the single place is :func:`ahmpc.pin_threads`)."""
    ahmpc.pin_threads(force=True)


# --------------------------------------------------------------------------------------------
# arguments, config, errors
# --------------------------------------------------------------------------------------------


def parser(description: str, systems: str | None = None) -> argparse.ArgumentParser:
    """Common stage arguments; ``systems="one"`` adds ``--system``, ``"many"`` adds ``--systems``."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--params", default=PARAMS_FILE, help=f"params file (default: {PARAMS_FILE})")
    p.add_argument("--root", default=".", help="project root holding data/ and reports/")
    if systems == "one":
        p.add_argument("--system", required=True, choices=list(SYSTEMS))
    elif systems == "many":
        p.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    return p


def load(args: argparse.Namespace) -> Config:
    return load_config(args.params)



def start(description: str, systems: str | None, argv: list[str] | None) -> tuple[argparse.Namespace, Config, Any]:
    """A stage's arguments, its checked config and its :class:`~ahmpc.evaluation.records.Records`."""
    from ahmpc.evaluation.records import Records

    args = parser(description, systems).parse_args(argv)
    return args, load(args), Records(args.root)


def cli(main: Callable[[], Any]) -> None:
    """Run a stage's ``main``: user errors (:class:`ahmpc.errors.UserError`: config, inputs, models, compiled libraries) end in one line naming the file and
    key on stderr with exit status 2, no traceback; an interrupt exits with 128 + signal."""
    try:
        main()
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt as exc:  # Interrupted, or Ctrl-C outside a pool
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"interrupted ({signal.Signals(signum).name}): queued jobs cancelled, workers stopped; "
              "finished jobs are kept in *.partial and resumed by a rerun", file=sys.stderr)
        raise SystemExit(128 + signum) from None


# --------------------------------------------------------------------------------------------
# atomic outputs
# --------------------------------------------------------------------------------------------


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON atomically (temporary file, then rename)."""
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1, default=float))


@contextlib.contextmanager
def atomic_file(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path``, renamed onto it when the block ends without error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def replace_dir(new: Path, out: Path) -> None:
    """Put the finished folder ``new`` at ``out``: the old ``out`` is moved aside first and
    deleted last, so ``out`` is never half-written."""
    new, out = Path(new), Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    old = out.with_name(f".{out.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if out.exists():
        out.rename(old)
    new.rename(out)
    shutil.rmtree(old, ignore_errors=True)


def replace_dir_with_files(out: Path, file_sets: Iterable[dict[str, bytes]]) -> None:
    """Replace the folder ``out`` by one holding ``file_sets`` (built beside it, then swapped in)."""
    new = Path(out).with_name(f".{Path(out).name}.new")
    shutil.rmtree(new, ignore_errors=True)
    new.mkdir(parents=True)
    for files in file_sets:
        write_files(new, files)
    replace_dir(new, out)


def read_files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` by relative path (how a job hands its outputs back)."""
    folder = Path(folder)
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def write_files(folder: Path, files: dict[str, bytes]) -> None:
    for rel, data in files.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(data)


def in_scratch(fn: Callable[..., Any], *args: Any, inputs: dict[str, bytes] | None = None) -> tuple[Any, dict[str, bytes]]:
    """``fn(out, *args)`` in a private temporary folder ``out``; its result and the files it wrote.

    With ``inputs`` (file name -> bytes, read by the stage process) the files are written to
    a second temporary folder first, passed as ``fn(out, *args, inputs=folder)``. Jobs read
    and write files only this way, so a job on a Ray node without the project's file system
    works the same as a local one: the stage process reads every input and writes every output.
    """
    with tempfile.TemporaryDirectory(prefix="ahmpc-job-") as d:
        out = Path(d) / "out"
        out.mkdir()
        kwargs = {}
        if inputs is not None:
            write_files(Path(d) / "in", inputs)
            kwargs["inputs"] = Path(d) / "in"
        result = fn(out, *args, **kwargs)
        return result, read_files(out)


def scratch_job(fn: Callable[..., Any], *args: Any) -> tuple[Any, dict[str, bytes]]:
    """A pool job: one thread, then ``fn(out, *args[:-1], inputs=...)`` in scratch folders
    (:func:`in_scratch`) with ``args[-1]`` the input files (name -> bytes). Stages pass
    ``functools.partial(scratch_job, <module-level fn>)`` to the pool (picklable for both backends)."""
    pin_threads()
    return in_scratch(fn, *args[:-1], inputs=args[-1])


def write_evaluation(records: Any, system: str, kind: str, results: list) -> Any:
    """Outputs of an evaluate stage from its jobs' ``((steps, episodes), files)``: the step
    table (parquet), the episode table (CSV) and the recordings folder, each replaced whole."""
    import pandas as pd

    steps = pd.concat([r[0][0] for r in results], ignore_index=True)
    eps = pd.concat([r[0][1] for r in results], ignore_index=True)
    with atomic_file(records.steps(system, kind)) as tmp:
        steps.to_parquet(tmp)
    with atomic_file(records.episodes(system, kind)) as tmp:
        eps.to_csv(tmp, index=False)
    replace_dir_with_files(records.recordings(system, kind), [files for _, files in results])
    return eps


def _parquet_bytes(frame: Any) -> bytes:
    import io

    buf = io.BytesIO()
    frame.to_parquet(buf)
    return buf.getvalue()


class KeptJobs:
    """The jobs of an evaluate stage, resumable, for one kind of policy (``fixed``, ``rl``, ...).

    Each finished job is kept in ``records.evaluation_jobs(system, kind)`` + ``.partial`` (its
    step and episode tables as parquet, exact, and its recordings) and skipped by a rerun with
    the same ``stamp`` (:func:`fingerprint`). :meth:`run` may be called more than once (a stage
    whose later jobs depend on earlier results); :meth:`write` writes every system's outputs
    from the kept jobs in the order they were run (:func:`write_evaluation`) and removes the
    partial folders.
    """

    def __init__(self, records: Any, kind: str, systems: Iterable[str], stamp: str):
        self.records, self.kind = records, kind
        self.partials = {system: Partial(records.evaluation_jobs(system, kind), stamp) for system in systems}
        self.names: dict[str, list[str]] = {system: [] for system in self.partials}

    def run(self, groups: dict[str, list[tuple[str, tuple]]], fn: Callable, workers: int, label: str,
            backend: str) -> dict[str, Any]:
        """``fn(*job)`` -> ``((steps, episodes), recording files)`` for every ``(name, job)`` of every
        system in ``groups`` not kept yet; returns the episode tables of these jobs per system."""
        import pandas as pd

        todo = [(system, name, job) for system, pairs in groups.items() for name, job in pairs
                if not self.partials[system].done(name)]
        kept = sum(len(pairs) for pairs in groups.values()) - len(todo)
        if kept:
            print(f"[{label}] resuming: {kept} finished jobs kept in "
                  f"{', '.join(str(p.path) for p in self.partials.values())}")

        def store(i: int, result: tuple) -> None:
            system, name, _ = todo[i]
            (steps, eps), files = result
            self.partials[system].finish(name, {"steps.parquet": _parquet_bytes(steps),
                                                "episodes.parquet": _parquet_bytes(eps),
                                                **{f"recordings/{rel}": data for rel, data in files.items()}})

        run_pool(fn, [job for _, _, job in todo], workers, label, backend, on_done=store)
        for system, pairs in groups.items():
            self.names[system] += [name for name, _ in pairs]
        return {system: pd.concat([pd.read_parquet(self.partials[system].job(name) / "episodes.parquet")
                                   for name, _ in pairs], ignore_index=True)
                for system, pairs in groups.items() if pairs}

    def write(self) -> dict[str, Any]:
        """Every system's step table, episode table and recordings; returns the episode tables."""
        import pandas as pd

        out = {}
        for system, partial in self.partials.items():
            results = []
            for name in self.names[system]:
                folder = partial.job(name)
                files = read_files(folder / "recordings") if (folder / "recordings").is_dir() else {}
                results.append(((pd.read_parquet(folder / "steps.parquet"),
                                 pd.read_parquet(folder / "episodes.parquet")), files))
            out[system] = write_evaluation(self.records, system, self.kind, results)
            shutil.rmtree(partial.path)
        return out


def run_evaluation(records: Any, kind: str, groups: dict[str, list[tuple[str, tuple]]], fn: Callable,
                   workers: int, label: str, backend: str, stamp: str) -> dict[str, Any]:
    """An evaluate stage's independent jobs, resumable (:class:`KeptJobs`): ``groups`` maps a
    system to its ``(name, job)`` pairs; returns the written episode table per system."""
    jobs = KeptJobs(records, kind, groups, stamp)
    jobs.run(groups, fn, workers, label, backend)
    return jobs.write()


# --------------------------------------------------------------------------------------------
# resumable stages
# --------------------------------------------------------------------------------------------


def stage_sources(stage: str | None) -> list[Path]:
    """The package's source files a stage depends on: its ``src/ahmpc`` dependencies in the
    project's ``dvc.yaml`` (a folder: every ``.py`` below it), so that a change elsewhere in
    the package (the report code, a tool) keeps the stage's finished jobs; that list covers the
    import closure of the stage's module (``tests/test_dvc_deps.py``). Without a stage name, a
    ``dvc.yaml`` beside the package's ``src/`` or the stage in it: every source file."""
    package = Path(ahmpc.__file__).parent
    every = sorted(package.rglob("*.py"))
    dvc_yaml = package.parent.parent / "dvc.yaml"
    if stage is None or package.parent.name != "src" or not dvc_yaml.is_file():
        return every
    import yaml

    deps = (yaml.safe_load(dvc_yaml.read_text()).get("stages", {}).get(stage) or {}).get("deps")
    if not deps:
        return every
    files: set[Path] = set()
    for dep in deps:
        path = package.parent.parent / str(dep)
        if path.is_relative_to(package) and path.is_dir():
            files.update(path.rglob("*.py"))
        elif path.is_relative_to(package) and path.is_file():
            files.add(path)
    return sorted(files) or every


def fingerprint(cfg: Config, inputs: Iterable[Path] = (), stage: str | None = None) -> str:
    """Hash of the resolved config, the bytes of the input files (folders: every file) and the
    source the stage depends on (:func:`stage_sources`): a finished job kept in ``.partial``
    is reused only if all are unchanged."""
    h = hashlib.sha256(json.dumps(to_dict(cfg), sort_keys=True, default=str).encode())
    package = Path(ahmpc.__file__).parent
    files = [*(("src", p) for p in stage_sources(stage))]
    for path in inputs:
        path = Path(path)
        files += [("input", p) for p in (sorted(path.rglob("*")) if path.is_dir() else [path]) if p.is_file()]
    for kind, p in files:
        rel = p.relative_to(package) if kind == "src" else p
        h.update(f"{kind}:{rel}:".encode())
        h.update(p.read_bytes())
    return h.hexdigest()


class Partial:
    """``<out>.partial``: the finished jobs of a stage, kept across runs with the same fingerprint.

    A job's outputs land in ``<partial>/<name>`` only once complete (written to
    ``.<name>.tmp`` and renamed), so :meth:`done` never sees half a job. A different
    fingerprint (config, inputs or code changed) clears the folder.
    """

    STAMP = "fingerprint.txt"

    def __init__(self, out: Path, stamp: str):
        self.out = Path(out)
        self.path = self.out.with_name(self.out.name + ".partial")
        stamp_file = self.path / self.STAMP
        if self.path.exists() and not (stamp_file.is_file() and stamp_file.read_text() == stamp):
            shutil.rmtree(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        for leftover in self.path.glob(".*.tmp"):
            shutil.rmtree(leftover, ignore_errors=True)
        with atomic_file(stamp_file) as tmp:
            tmp.write_text(stamp)

    def job(self, name: str) -> Path:
        return self.path / name

    def done(self, name: str) -> bool:
        return self.job(name).is_dir()

    def finish(self, name: str, files: dict[str, bytes]) -> Path:
        """Store a finished job's files under ``name`` (complete or not at all)."""
        tmp = self.path / f".{name.replace('/', '_')}.tmp"  # a name may be nested, e.g. "r1/N10"
        shutil.rmtree(tmp, ignore_errors=True)
        write_files(tmp, files)
        tmp.mkdir(parents=True, exist_ok=True)
        self.job(name).parent.mkdir(parents=True, exist_ok=True)
        tmp.rename(self.job(name))
        return self.job(name)

    def publish(self) -> None:
        """Move the complete result to ``out`` (the old one is replaced, never half-written)."""
        (self.path / self.STAMP).unlink()
        replace_dir(self.path, self.out)


# --------------------------------------------------------------------------------------------
# worker pools
# --------------------------------------------------------------------------------------------


class _Signals:
    """The signal an :func:`_interruptible` block received, and its re-delivery.

    Python runs a signal handler at the next bytecode of the main thread, which may be
    inside a garbage-collector callback (JAX registers one) where a raised exception is
    printed and dropped. So once a signal came, a helper thread re-delivers it every
    ``REPEAT_S`` (``_thread.interrupt_main``) until :meth:`ack` says the stage caught it.
    """

    REPEAT_S = 0.5

    def __init__(self) -> None:
        self.signum: int | None = None
        self._caught = threading.Event()
        self._lock = threading.Lock()

    def received(self, signum: int) -> None:
        if self.signum is None:
            self.signum = signum
            threading.Thread(target=self._repeat, daemon=True).start()

    def _repeat(self) -> None:
        while not self._caught.wait(self.REPEAT_S):
            with self._lock:
                if not self._caught.is_set():
                    _thread.interrupt_main(self.signum)

    def ack(self) -> None:
        """The stage caught the interrupt: stop re-delivering it."""
        with self._lock:
            self._caught.set()


@contextlib.contextmanager
def _interruptible() -> Iterator[_Signals]:
    """SIGINT and SIGTERM raise :class:`Interrupted` in the stage process while jobs run."""
    received = _Signals()

    def handler(signum, frame):
        received.received(signum)
        raise Interrupted(signum)

    if multiprocessing.current_process().name != "MainProcess" or not _in_main_thread():
        yield received
        return
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        received.ack()
        for s, h in previous.items():
            signal.signal(s, h)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _worker_init(parent: int) -> None:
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


def _stop_children(grace_s: float = 3.0) -> None:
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
    cluster at ``RAY_ADDRESS`` or a local Ray instance of ``workers`` CPUs. On SIGINT/SIGTERM
    the queued jobs are cancelled, the running ones stopped and :class:`Interrupted` raised
    within seconds. If a job fails, the queued ones are cancelled, the running ones finish
    (their results are not lost to a resuming stage) and the job's error is raised.
    """
    jobs = list(jobs)
    on_done = on_done or (lambda i, result: None)
    if backend == "ray":
        return _run_ray(fn, jobs, workers, label, on_done)
    if backend != "process":
        raise ValueError(f"unknown backend {backend!r}; expected 'process' or 'ray'")
    t0 = time.perf_counter()
    if not jobs:
        return []
    # jobs always run in worker processes, also with one worker: the stage process only waits
    # and stores, so a signal reaches it in Python code (raised inside a C extension such as
    # a CasADi call it would become a SystemError) and stopping the workers stops the work
    with _interruptible() as received:
        pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs))), initializer=_worker_init,
                                   initargs=(os.getpid(),), mp_context=multiprocessing.get_context("spawn"))
        try:
            futures = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
            results: dict[int, Any] = {}
            pending = set(futures)
            error: BaseException | None = None
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    if fut.cancelled():
                        continue
                    if fut.exception() is not None:
                        if error is None:  # cancel the queued jobs, let the running ones finish
                            error = fut.exception()
                            for other in pending:
                                other.cancel()
                        continue
                    i = futures[fut]
                    results[i] = fut.result()
                    on_done(i, results[i])
                    print(f"[{label}] {len(results)}/{len(jobs)} done ({time.perf_counter() - t0:.0f} s)", flush=True)
            if error is not None:
                pool.shutdown(wait=True)
                raise error
        except Interrupted:
            received.ack()
            pool.shutdown(wait=False, cancel_futures=True)
            _stop_children()
            raise
        pool.shutdown(wait=True)
    return [results[i] for i in range(len(jobs))]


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
    # thread variables in the task's environment before its first import; code is imported by
    # name on the node (the package must be installed there, docs/cluster.md)
    env = {"env_vars": {v: "1" for v in ahmpc.THREAD_VARS}}
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_task).options(runtime_env=env)
    t0 = time.perf_counter()
    refs: list = []
    received = _Signals()
    try:
        with _interruptible() as received:
            refs = [task.remote(fn, job) for job in jobs]
            index = {ref: i for i, ref in enumerate(refs)}
            results: dict[int, Any] = {}
            pending = list(refs)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                try:
                    results[index[ready[0]]] = ray.get(ready[0])
                except ray.exceptions.RayTaskError as exc:
                    for ref in pending:
                        ray.cancel(ref)
                    raise exc.as_instanceof_cause() from None
                on_done(index[ready[0]], results[index[ready[0]]])
                print(f"[{label}] {len(results)}/{len(jobs)} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    except KeyboardInterrupt as exc:  # Ray's wait turns our Interrupted into a plain KeyboardInterrupt
        received.ack()
        for ref in refs:
            ray.cancel(ref, force=True)
        raise Interrupted(getattr(exc, "signum", None) or received.signum or signal.SIGINT) from None
    finally:
        if started:
            ray.shutdown()
    return [results[i] for i in range(len(jobs))]


# --------------------------------------------------------------------------------------------
# provenance and timings
# --------------------------------------------------------------------------------------------


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("casadi", "cvxpy", "gymnasium", "stable-baselines3", "torch", "numpy", "pandas", "rerun-sdk"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def git_revision() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_provenance(out_dir: Path, cfg: Config, extra: dict[str, Any] | None = None) -> None:
    """Resolved config, git revision, versions and machine next to a stage's outputs."""
    info = {"config": to_dict(cfg), "git_revision": git_revision(), "versions": versions(),
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count()}, **(extra or {})}
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_file(out_dir / "provenance.json") as tmp:
        tmp.write_text(json.dumps(info, indent=1, default=str))


class Timer:
    """Wall time of a stage, written to ``reports/timings/<stage>.json``.

    An interrupted run (Ctrl-C, SIGTERM, an error) is appended to ``<stage>.interrupted.json``
    beside it; the run that completes the stage folds those in (``interrupted_runs``,
    ``wall_s_total``) and removes the side file, so a resumed stage reports all the time it took.
    """

    def __init__(self, root: Path, stage: str):
        from ahmpc.evaluation.records import Records

        self.path = Records(root).timing(stage)
        self.side = self.path.with_name(f"{stage}.interrupted.json")
        self.stage = stage

    def __enter__(self) -> "Timer":
        self.started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        self.t0 = time.perf_counter()
        return self

    def _previous(self) -> list[dict[str, Any]]:
        try:
            runs = json.loads(self.side.read_text())
        except (OSError, ValueError):
            return []
        return runs if isinstance(runs, list) else []

    def __exit__(self, exc_type, exc, tb) -> None:
        run = {"started": self.started, "wall_s": time.perf_counter() - self.t0}
        if exc_type is not None:
            write_json(self.side, self._previous() + [{**run, "ended_by": exc_type.__name__}])
            return
        previous = self._previous()
        write_json(self.path, {"stage": self.stage, **run,
                               "wall_s_total": run["wall_s"] + sum(r["wall_s"] for r in previous),
                               "interrupted_runs": previous,
                               "cpus": os.cpu_count(), "platform": platform.platform()})
        self.side.unlink(missing_ok=True)
