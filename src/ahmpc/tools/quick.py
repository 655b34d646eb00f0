"""Quick profile: the whole pipeline with tiny budgets in a scratch copy of the project.

``python -m ahmpc.tools.quick [--dir DIR]`` copies the project's sources (not ``data/``,
``reports/``, caches or the venv) to ``DIR`` (default: :func:`default_dir`, one folder per
project under the temporary directory; ``make quick QUICK_DIR=...``), applies the
overrides of ``params_quick.yaml`` to ``params.yaml``, initialises git and DVC there and
runs ``dvc repro``. The committed results of the real project are never touched.

``DIR`` is recreated only if it is empty or holds the marker file :data:`MARKER` that this
tool wrote when it created it; never the project, a folder inside or above it, or the home
folder or one above it.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from ahmpc.config import ConfigError, config_from_dict, read_yaml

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
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    (target / MARKER).write_text(f"scratch copy of {Path(project).resolve()} made by ahmpc.tools.quick; "
                                 "deleted and recreated by its next run\n")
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
        print("[quick] $", " ".join(cmd[-3:] if cmd[0] == sys.executable else cmd), flush=True)
        subprocess.run(cmd, cwd=target, env=env, check=True)
    print(f"[quick] pipeline ran in {time.perf_counter() - t0:.0f} s in {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
