"""A stage's wall time: :class:`Timer` (``reports/timings/<stage>.json``)."""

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


class Timer:
    """Wall time of a stage, written to ``reports/timings/<stage>.json``.

    An interrupted run (Ctrl-C, SIGTERM, an error other than a refused input) is appended to
    ``<stage>.interrupted.json`` beside it; the run that completes the stage folds those in (``interrupted_runs``,
    ``wall_s_total``) and removes the side file, so a resumed stage reports all the time it took.
    """

    def __init__(self, root: Path, stage: str):
        from ahmpc.rollout.records import Records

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
        if exc_type is not None and issubclass(exc_type, UserError):  # refused: nothing ran, nothing to count
            return
        if exc_type is not None:
            write_json(self.side, self._previous() + [{**run, "ended_by": exc_type.__name__}])
            return
        previous = self._previous()
        write_json(self.path, {"stage": self.stage, **run,
                               "wall_s_total": run["wall_s"] + sum(r["wall_s"] for r in previous),
                               "interrupted_runs": previous,
                               "cpus": os.cpu_count(), "platform": platform.platform()})
        self.side.unlink(missing_ok=True)
