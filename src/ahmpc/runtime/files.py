"""Atomic outputs (:func:`write_json`, :func:`atomic_file`, :func:`replace_dir`) and the
scratch folders of a job (:func:`in_scratch`: a job writes into a private folder and returns
its files, so it may run on any node)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator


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
    """Write ``files`` (relative path -> bytes) under ``folder``; an ``OSError`` names the file
    (a full disk raises ENOSPC from the write, which names none)."""
    for rel, data in files.items():
        path = Path(folder) / rel
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        except OSError as exc:
            if exc.filename is not None:
                raise
            raise OSError(exc.errno, exc.strerror, str(path)) from None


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

