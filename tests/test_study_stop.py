"""`make study` stopped by SIGTERM in the middle of a stage, then rerun: no process is left
behind, and the rerun's records equal those of an uninterrupted run.

Slow (a quick profile and a half, several minutes): ``pytest -m slow tests/test_study_stop.py``.
The study runs on the quick params in the quick tool's scratch copy (``ahmpc.tools.quick.prepare``),
with this checkout's virtual environment: ``PY`` is a stand-in for its python that skips
``pip`` (the install step of ``make study`` installs nothing) and runs everything else. The
uninterrupted run to compare with is ``$AHMPC_QUICK_BASE`` if set (a finished quick profile of
the same code's results), else a quick profile made here first.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ahmpc.tools.compare import compare
from ahmpc.tools.quick import prepare
from test_faults import _session

ROOT = Path(__file__).resolve().parents[1]
STOP_S = 60  # the stopped tree must be gone by then


def _env(scratch: Path) -> dict[str, str]:
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
            "PYTHONPATH": str(scratch / "src"), "MPLBACKEND": "Agg"}


def _study(python: Path) -> list[str]:
    return [shutil.which("make") or "make", "--no-print-directory", f"PY={python}", "study"]


def _python_without_pip(folder: Path) -> Path:
    folder.mkdir()
    shim = folder / "python"
    shim.write_text(f'#!/bin/sh\ncase "$1 $2" in "-m pip") exit 0;; esac\nexec {sys.executable} "$@"\n')
    shim.chmod(0o755)
    return shim


@pytest.mark.slow
def test_make_study_stopped_mid_stage_leaves_nothing_and_resumes_to_the_same_records(tmp_path):
    base = Path(os.environ["AHMPC_QUICK_BASE"]) if os.environ.get("AHMPC_QUICK_BASE") else tmp_path / "base"
    if not os.environ.get("AHMPC_QUICK_BASE"):
        subprocess.run([sys.executable, "-m", "ahmpc.tools.quick", "--project", str(ROOT), "--dir", str(base)],
                       check=True, capture_output=True)
    scratch = tmp_path / "study"
    prepare(ROOT, scratch)
    env = _env(scratch)
    for cmd in (["git", "init", "-q"], [sys.executable, "-m", "dvc", "init", "-q"],
                [sys.executable, "-m", "dvc", "config", "core.analytics", "false"]):
        subprocess.run(cmd, cwd=scratch, env=env, check=True, capture_output=True)
    venv = Path(sys.executable).parent.parent  # the recipes' .venv: this one's parts, the install stamp apart
    (scratch / ".venv").mkdir()
    for part in venv.iterdir():  # bin, lib, pyvenv.cfg, share (jupyter's templates), ...
        if part.name != ".installed":
            (scratch / ".venv" / part.name).symlink_to(part)
    python = _python_without_pip(tmp_path / "bin")

    log = (tmp_path / "first.log").open("w")
    proc = subprocess.Popen(_study(python), cwd=scratch, env=env, start_new_session=True, stdout=log,
                            stderr=subprocess.STDOUT)
    partial = scratch / "data" / "fixed" / "collision_avoidance.partial"  # the second collect stage
    deadline = time.monotonic() + 1800
    while not any(p.is_dir() for p in partial.glob("r*/N*")):  # one job finished, the others running
        assert proc.poll() is None, (tmp_path / "first.log").read_text()[-3000:]
        assert time.monotonic() < deadline
        time.sleep(0.2)
    tree = [p.pid for p in _session(proc.pid)]
    assert len(tree) >= 5  # make, the step's shell, dvc, the stage, its workers
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=STOP_S)
    end = time.monotonic() + STOP_S
    while _session(proc.pid) and time.monotonic() < end:
        time.sleep(0.2)
    left = [" ".join(p.cmdline())[:100] for p in _session(proc.pid)]
    for p in _session(proc.pid):
        p.kill()
    assert left == [], f"left running after SIGTERM to make: {left}"
    assert proc.returncode != 0
    assert partial.is_dir()  # the finished jobs are kept for the rerun

    rerun = subprocess.run(_study(python), cwd=scratch, env=env, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stdout[-3000:] + rerun.stderr[-3000:]
    assert "resuming: " in rerun.stdout or "resuming: " in rerun.stderr
    lines = []
    assert compare(base, scratch, log=lines.append) == 0, "\n".join(lines)
