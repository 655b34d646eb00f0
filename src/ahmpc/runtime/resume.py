"""Resumable many-job stages: :class:`Partial` (the ``<out>.partial`` folder keeps finished
jobs while the fingerprint of config, inputs and code is unchanged) and :class:`KeptJobs`
(the jobs of an evaluate stage, with their step tables, episode tables and recordings)."""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path
from typing import Any, Callable, Iterable

from ahmpc.runtime.cli import InputError
from ahmpc.runtime.files import atomic_file, read_files, replace_dir, replace_dir_with_files, write_files
from ahmpc.runtime.pool import run_pool


def write_evaluation(records: Any, system: str, kind: str, results: list) -> Any:
    """Outputs of an evaluate stage from its jobs' ``((steps, episodes), files)``: the step
    tables (parquet: every set under ``data/``, the sets the analysis reads under ``reports/``,
    :func:`ahmpc.rollout.records.step_sets`), the episode table (CSV) and the recordings folder,
    each replaced whole."""
    import pandas as pd

    from ahmpc.rollout.records import step_sets

    steps = pd.concat([r[0][0] for r in results], ignore_index=True)
    eps = pd.concat([r[0][1] for r in results], ignore_index=True)
    with atomic_file(records.all_steps(system, kind)) as tmp:
        steps.to_parquet(tmp)
    with atomic_file(records.steps(system, kind)) as tmp:
        steps[steps["set"].isin(step_sets(kind))].reset_index(drop=True).to_parquet(tmp)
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
            backend: str, first: Callable[[str], bool] | None = None) -> dict[str, Any]:
        """``fn(*job)`` -> ``((steps, episodes), recording files)`` for every ``(name, job)`` of every
        system in ``groups`` not kept yet; returns the episode tables of these jobs per system.

        ``first(name)``: the jobs to start before the others (the few long ones, so that the
        workers finish together instead of one running the last long job alone); the results
        and the written tables do not depend on the order jobs run in."""
        import pandas as pd

        todo = [(system, name, job) for system, pairs in groups.items() for name, job in pairs
                if not self.partials[system].done(name)]
        if first is not None:
            todo.sort(key=lambda item: not first(item[1]))  # stable: the listed order within each part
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
            partial.remove()
        return out


def run_evaluation(records: Any, kind: str, groups: dict[str, list[tuple[str, tuple]]], fn: Callable,
                   workers: int, label: str, backend: str, stamp: str) -> dict[str, Any]:
    """An evaluate stage's independent jobs, resumable (:class:`KeptJobs`): ``groups`` maps a
    system to its ``(name, job)`` pairs; returns the written episode table per system."""
    jobs = KeptJobs(records, kind, groups, stamp)
    jobs.run(groups, fn, workers, label, backend)
    return jobs.write()


class Partial:
    """``<out>.partial``: the finished jobs of a stage, kept across runs with the same fingerprint.

    A job's outputs land in ``<partial>/<name>`` only once complete (written to
    ``.<name>.tmp`` and renamed), so :meth:`done` never sees half a job. A different
    fingerprint (config, inputs or code changed) clears the folder. The folder is locked for the
    run that opened it (``flock`` on ``<partial>/.lock``, ended by the kernel with the run): a
    second run of the stage while the first still works on it is refused in one line, and a
    killed run's folder is resumed (its half-stored jobs cleared), never raced.
    """

    STAMP = "fingerprint.txt"
    LOCK = ".lock"
    _held: dict[Path, int] = {}  # partial folder -> locked descriptor, of this process

    def __init__(self, out: Path, stamp: str):
        self.out = Path(out)
        self.path = self.out.with_name(self.out.name + ".partial")
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock()
        stamp_file = self.path / self.STAMP
        if not (stamp_file.is_file() and stamp_file.read_text() == stamp):
            for entry in self.path.iterdir():
                if entry.name != self.LOCK:
                    shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
        for leftover in self.path.glob(".*.tmp"):
            shutil.rmtree(leftover, ignore_errors=True)
        with atomic_file(stamp_file) as tmp:
            tmp.write_text(stamp)

    def _lock(self) -> None:
        key = self.path.resolve()
        if key in Partial._held:
            return
        fd = os.open(self.path / self.LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip()
            os.close(fd)
            raise InputError(f"{self.path}: in use by another run of this stage (pid {holder or '?'}); "
                             "wait for it to end or stop it, then rerun") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        Partial._held[key] = fd

    def release(self) -> None:
        """End this process's lock of the folder (its end does the same)."""
        fd = Partial._held.pop(self.path.resolve(), None)
        if fd is not None:
            os.close(fd)

    def job(self, name: str) -> Path:
        return self.path / name

    def done(self, name: str) -> bool:
        return self.job(name).is_dir()

    def finish(self, name: str, files: dict[str, bytes]) -> Path:
        """Store a finished job's files under ``name`` (complete or not at all; a copy stored
        before, by a run that was stopped, is replaced)."""
        tmp = self.path / f".{name.replace('/', '_')}.tmp"  # a name may be nested, e.g. "r1/N10"
        shutil.rmtree(tmp, ignore_errors=True)
        write_files(tmp, files)
        tmp.mkdir(parents=True, exist_ok=True)
        self.job(name).parent.mkdir(parents=True, exist_ok=True)
        if self.job(name).exists():
            shutil.rmtree(self.job(name))
        tmp.rename(self.job(name))
        return self.job(name)

    def publish(self) -> None:
        """Move the complete result to ``out`` (the old one is replaced, never half-written)."""
        (self.path / self.STAMP).unlink()
        (self.path / self.LOCK).unlink()
        self.release()
        replace_dir(self.path, self.out)

    def remove(self) -> None:
        """Delete the folder (its jobs were written elsewhere)."""
        shutil.rmtree(self.path)
        self.release()
