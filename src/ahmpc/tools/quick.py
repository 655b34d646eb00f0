"""Quick profile: the whole pipeline with tiny budgets in a scratch copy of the project.

``python -m ahmpc.tools.quick [--dir DIR]`` copies the project's sources (not ``data/``,
``reports/``, caches or the venv) to ``DIR`` (default ``/tmp/ahmpc-quick``), applies the
overrides of ``params_quick.yaml`` to ``params.yaml``, initialises git and DVC there and
runs ``dvc repro``. The committed results of the real project are never touched.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

from ahmpc.config import config_from_dict

COPY = ["src", "notebooks", "dvc.yaml", "params.yaml", "params_quick.yaml", "pyproject.toml", "Makefile",
        "reports/bench"]  # the benchmark is an input of the report stage, not a stage output


def merge(base: dict, override: dict, key: str = "") -> dict:
    """Recursive dict update; an override key absent from ``base`` is an error."""
    out = dict(base)
    for k, v in override.items():
        if k not in base:
            raise KeyError(f"params_quick.yaml: unknown key '{key}{k}'")
        out[k] = merge(base[k], v, f"{key}{k}.") if isinstance(v, dict) else v
    return out


def prepare(project: Path, target: Path) -> Path:
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    for name in COPY:
        src = project / name
        if src.is_dir():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copytree(src, target / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", ".ipynb_checkpoints"))
        elif src.is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target / name)
    params = yaml.safe_load((project / "params.yaml").read_text())
    quick = yaml.safe_load((project / "params_quick.yaml").read_text())
    merged = merge(params, quick)
    config_from_dict(merged)  # fail here, clearly, if the overrides make a bad config
    (target / "params.yaml").write_text(yaml.safe_dump(merged, sort_keys=False))
    return target


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--dir", default="/tmp/ahmpc-quick", help="scratch directory (recreated)")
    p.add_argument("--project", default=".", help="project root to copy")
    args = p.parse_args(argv)
    project, target = Path(args.project).resolve(), Path(args.dir).resolve()
    if target == project or project in target.parents and target.name in {"data", "reports", "src"}:
        raise SystemExit("refusing to run the quick profile inside the project")
    prepare(project, target)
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
