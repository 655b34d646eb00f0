"""What the analysis notebooks (``notebooks/*.py``) share: finding the project, saying what is missing.

* :func:`project_root`: the ``ROOT`` parameter if given (the ``notebooks`` stage passes the
  absolute root), else the nearest folder upwards of the working directory holding
  ``dvc.yaml`` (``jupyter nbconvert --execute notebooks/X.ipynb`` runs in ``notebooks/``);
* :func:`inputs_report`: a Markdown list of the records a notebook reads, present or missing,
  with the stage that writes each missing one;
* :func:`skip_remaining_cells`: when a notebook has nothing to analyse, every later cell
  prints why instead of failing on empty tables;
* :func:`paired_comparisons`: many paired bootstrap comparisons side by side, one worker process
  per core.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ahmpc.rollout.records import Records


def project_root(root: str | Path | None) -> Path:
    """``root`` resolved, or the project found from the working directory (see the module doc)."""
    return Path(root).resolve() if root else Records.find(Path.cwd()).root


def inputs_report(root: Path, needed: list[tuple[Path, str]]) -> tuple[str, list[Path]]:
    """Markdown lines ``present`` / ``missing (stage X)`` for ``(path, stage)`` pairs; also the missing paths."""
    lines, missing = [], []
    for path, stage in needed:
        rel = path.relative_to(root) if path.is_relative_to(root) else path
        if path.exists():
            lines.append(f"- `{rel}`: present")
        else:
            missing.append(path)
            lines.append(f"- `{rel}`: **missing**, written by the stage `{stage}` (`dvc repro {stage}`; "
                         "the test-set records from the committed models: `make recordings`)")
    return "\n".join(lines), missing


def skip_remaining_cells(reason: str) -> None:
    """In an IPython kernel, make every cell executed from now on print ``reason`` instead of running."""
    from IPython import get_ipython

    ip = get_ipython()
    if ip is None:
        raise RuntimeError(reason)
    ip.input_transformers_post.append(lambda lines: [f"print({reason!r})\n"])


def paired_comparisons(pairs: Sequence[tuple[np.ndarray, np.ndarray]], statistics: Any,
                       workers: int | None = None) -> list[Any]:
    """:func:`ahmpc.analysis.intervals.paired_comparison` of every ``(scores, reference)`` pair
    (run x episode matrices) with the bootstrap of ``statistics`` (seed, reps, confidence), in
    ``workers`` processes (default: one per core; :func:`ahmpc.runtime.pool.run_pool`), results
    in order. Every comparison seeds its own bootstrap, so the results are those of one call after
    the other. Prints one line, without times (the pool's per-job lines would fill the notebook,
    and its times would make two runs' outputs differ)."""
    from ahmpc.analysis.intervals import paired_comparison
    from ahmpc.runtime.pool import run_pool

    jobs = [(x, ref, statistics.seed, statistics.reps, statistics.confidence) for x, ref in pairs]
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    with contextlib.redirect_stdout(io.StringIO()):
        out = run_pool(paired_comparison, jobs, workers, "paired comparisons")
    print(f"{len(jobs)} paired comparisons, {statistics.reps} resamples each, on {workers} worker process(es)")
    return out
