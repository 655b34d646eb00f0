"""What the analysis notebooks (``notebooks/*.py``) share: finding the project, saying what is missing.

* :func:`project_root`: the ``ROOT`` parameter if given (the ``notebooks`` stage passes the
  absolute root), else the nearest folder upwards of the working directory holding
  ``dvc.yaml`` (``jupyter nbconvert --execute notebooks/X.ipynb`` runs in ``notebooks/``);
* :func:`inputs_report`: a Markdown list of the records a notebook reads, present or missing,
  with the stage that writes each missing one;
* :func:`skip_remaining_cells`: when a notebook has nothing to analyse, every later cell
  prints why instead of failing on empty tables.
"""

from __future__ import annotations

from pathlib import Path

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
