"""Quick profile: the whole pipeline with tiny budgets in a scratch copy of the project.

``python -m ahmpc.tools.quick [--dir DIR]`` copies the project's sources (not ``data/``,
``reports/``, caches or the venv) to ``DIR`` (default: :func:`default_dir`, one folder per
project under the temporary directory; ``make quick QUICK_DIR=...``), applies the
overrides of ``params_quick.yaml`` to ``params.yaml``, initialises git and DVC there and
runs ``dvc repro``. The committed results of the real project are never touched.

``DIR`` is recreated only if it is empty or holds the marker file :data:`MARKER` that this
tool wrote when it created it; never the project, a folder inside or above it, or the home
folder or one above it; and never while another run holds it (a lock on the marker, held until
the run ends: a second run with the same ``DIR`` is refused in one line).

SIGINT, SIGTERM or SIGHUP stop the whole pipeline (``dvc``, the stage, its workers: they run
in a process group of their own, :func:`ahmpc.supervise.run_group`) and end this tool with
one line and exit status 128 + signal; a failed command ends it with one line and its status.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

import yaml

from ahmpc.config import ConfigError, config_from_dict, read_yaml
from ahmpc.supervise import STOP_SIGNALS, Stopped, run_group

COPY = ["src", "notebooks", "dvc.yaml", "params.yaml", "params_quick.yaml", "pyproject.toml", "Makefile",
        "reports/bench"]  # the benchmark is an input of the report stage, not a stage output


MARKER = ".ahmpc-quick"  # written into every folder this tool creates; only such folders are recreated


def default_dir(project: Path) -> Path:
    """``<tmp>/ahmpc-quick-<project name>-<hash of its path>``: two projects or users never share one."""
    project = Path(project).resolve()
    tag = hashlib.sha256(str(project).encode()).hexdigest()[:8]
    return Path(tempfile.gettempdir()) / f"ahmpc-quick-{project.name}-{tag}"


def check_target(project: Path, target: Path) -> None:
    """Refuse (``SystemExit`` with one line) a ``target`` whose deletion could lose anything."""
    project, target = Path(project).resolve(), Path(target).resolve()
    home = Path.home().resolve()
    if target == project or target in project.parents or project in target.parents:
        raise SystemExit(f"error: --dir {target} is the project {project}, inside it or above it; choose another folder")
    if target == home or target in home.parents:
        raise SystemExit(f"error: --dir {target} is the home folder or above it; choose another folder")
    if target.exists() and not target.is_dir():
        raise SystemExit(f"error: --dir {target} is a file; choose another folder")
    if target.is_dir() and any(target.iterdir()) and not (target / MARKER).is_file():
        raise SystemExit(f"error: --dir {target} is not empty and was not created by the quick profile "
                         f"(no {MARKER} in it); choose an empty or new folder")


_held: dict[Path, int] = {}  # folder -> descriptor of its locked marker, held until this process ends


def hold(target: Path, project: Path | None = None) -> None:
    """Lock ``target``'s marker for this process (until it exits), or refuse in one line if
    another live run holds it. The lock is the kernel's (``flock``): it ends with its process,
    also a killed one, so a stale marker never blocks."""
    target = Path(target).resolve()
    if target in _held:
        return
    marker = target / MARKER
    fd = os.open(marker, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 4096).decode(errors="replace").rpartition("pid ")[2].split()[:1]
        os.close(fd)
        raise SystemExit(f"error: --dir {target} is in use by another quick run"
                         f"{f' (pid {holder[0]})' if holder else ''}; wait for it to end or choose another folder") from None
    origin = f" of {Path(project).resolve()}" if project is not None else ""
    text = (f"scratch copy{origin} made by ahmpc.tools.quick; deleted and recreated by its next run; "
            f"in use by pid {os.getpid()}\n").encode()
    os.ftruncate(fd, 0)
    os.pwrite(fd, text, 0)
    _held[target] = fd


def merge(base: dict, override: dict, key: str = "") -> dict:
    """Recursive dict update; an override key absent from ``base`` is an error."""
    out = dict(base)
    for k, v in override.items():
        if k not in base:
            raise ConfigError(f"params_quick.yaml: unknown key '{key}{k}'")
        out[k] = merge(base[k], v, f"{key}{k}.") if isinstance(v, dict) else v
    return out


def prepare(project: Path, target: Path) -> Path:
    """Recreate ``target`` as a scratch copy of ``project`` with the quick params; the params are
    checked and ``target`` is checked (:func:`check_target`) before anything is deleted."""
    params = read_yaml(project / "params.yaml")  # strict: duplicate keys are errors
    quick = read_yaml(project / "params_quick.yaml")
    merged = merge(params, quick)
    config_from_dict(merged, f"{project / 'params.yaml'} with {project / 'params_quick.yaml'}")
    check_target(project, target)
    target.mkdir(parents=True, exist_ok=True)
    hold(target, project)  # the marker stays (it carries the lock); everything else of the last run goes
    for entry in target.iterdir():
        if entry.name != MARKER:
            shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
    for name in COPY:
        src = project / name
        if src.is_dir():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copytree(src, target / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", ".ipynb_checkpoints"))
        elif src.is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target / name)
    (target / "params.yaml").write_text(yaml.safe_dump(merged, sort_keys=False))
    return target


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--dir", default=None, help="scratch directory, recreated if it is empty or made by this tool "
                                                "(default: one per project under the temporary directory)")
    p.add_argument("--project", default=".", help="project root to copy")
    args = p.parse_args(argv)
    project = Path(args.project).resolve()
    target = Path(args.dir).resolve() if args.dir else default_dir(project)

    def stop(signum, frame):
        raise Stopped(signum)

    previous = {s: signal.signal(s, stop) for s in STOP_SIGNALS}  # while copying; run_group forwards later
    try:
        return _run(project, target)
    except Stopped as exc:
        print(f"[quick] stopped by {exc.name}: the pipeline in {target} was stopped, no process of it is left; "
              "a rerun of quick starts afresh", file=sys.stderr)
        return 128 + exc.signum
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _run(project: Path, target: Path) -> int:
    try:
        prepare(project, target)
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from None
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(target / "src")  # the copy's sources, not the installed ones
    env.setdefault("MPLBACKEND", "Agg")
    dvc = [sys.executable, "-m", "dvc"]
    t0 = time.perf_counter()
    for cmd in (["git", "init", "-q"], dvc + ["init", "-q"], dvc + ["config", "core.analytics", "false"],
                dvc + ["repro"]):
        shown = " ".join(cmd[2:] if cmd[0] == sys.executable else cmd)  # dvc ..., not python -m dvc ...
        print("[quick] $", shown, flush=True)
        rc = run_group(cmd, cwd=target, env=env)
        if rc != 0:
            print(f"error: `{shown}` in {target} failed with exit status {rc} (its output above says why); "
                  "a rerun of quick starts afresh", file=sys.stderr)
            return rc
    print(f"[quick] pipeline ran in {time.perf_counter() - t0:.0f} s in {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
