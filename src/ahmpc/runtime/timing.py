"""A stage's wall time and its floor: :class:`Timer` (``reports/timings/<stage>.json``)."""

from __future__ import annotations

import datetime
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from ahmpc.errors import UserError
from ahmpc.runtime.files import write_json
from ahmpc.runtime.floor import merge_runs, stage_report
from ahmpc.tally import TALLY


def cpu_info() -> tuple[str | None, list[str]]:
    """The CPU model and its SIMD flags that move floating-point results (Linux ``/proc/cpuinfo``;
    the same fields as the Makefile's ``make_study.jsonl`` lines)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None, []
    fields: dict[str, str] = {}
    for key, _, value in (line.partition(":") for line in text.splitlines() if ":" in line):
        fields.setdefault(key.strip(), value.strip())  # the first processor's
    flags = set(fields.get("flags", "").split())
    return fields.get("model name"), sorted(flags & {"fma", "avx2", "avx512f"})


class Timer:
    """Wall time of a stage, written to ``reports/timings/<stage>.json``, with what its jobs did
    and its floor (:mod:`ahmpc.runtime.floor`; the counts come from :data:`ahmpc.tally.TALLY`,
    emptied when the timer starts, and the benchmarks under ``reports/bench/``).

    An interrupted run (Ctrl-C, SIGTERM, an error other than a refused input) is appended to
    ``<stage>.interrupted.json`` beside it, with the tally of the jobs it finished; the run that
    completes the stage folds those in (``interrupted_runs``, ``wall_s_total``, the counts and the
    floor) and removes the side file, so a resumed stage reports all the time and work it took.
    """

    def __init__(self, root: Path, stage: str):
        from ahmpc.rollout.records import Records

        self.path = Records(root).timing(stage)
        self.side = self.path.with_name(f"{stage}.interrupted.json")
        self.bench_dir = Path(root) / "reports" / "bench"
        self.stage = stage

    def __enter__(self) -> "Timer":
        self.started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        TALLY.reset()
        self.t0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def _previous(self) -> list[dict[str, Any]]:
        try:
            runs = json.loads(self.side.read_text())
        except (OSError, ValueError):
            return []
        return runs if isinstance(runs, list) else []

    def __exit__(self, exc_type, exc, tb) -> None:
        run = {"started": self.started, "wall_s": time.perf_counter() - self.t0,
               "cpu_s": time.process_time() - self.c0, "work": TALLY.snapshot()}
        if exc_type is not None and issubclass(exc_type, UserError):  # refused: nothing ran, nothing to count
            return
        if exc_type is not None:
            write_json(self.side, self._previous() + [{**run, "ended_by": exc_type.__name__}])
            return
        previous = self._previous()
        runs = previous + [run]
        wall_total = sum(r["wall_s"] for r in runs)
        cpu_model, cpu_simd = cpu_info()
        work = merge_runs([r.get("work", {}) for r in runs])
        report = stage_report(work, wall_total, sum(r.get("cpu_s", 0.0) for r in runs), self.bench_dir, cpu_model,
                              cpu_simd)
        write_json(self.path, {"stage": self.stage, "started": run["started"], "wall_s": run["wall_s"],
                               "wall_s_total": wall_total,
                               "interrupted_runs": [{k: v for k, v in r.items() if k != "work"} for r in previous],
                               "cpus": os.cpu_count(), "platform": platform.platform(),
                               "cpu_model": cpu_model, "cpu_simd": cpu_simd, **report, "work": work})
        self.side.unlink(missing_ok=True)
