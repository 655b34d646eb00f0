"""Provenance of a stage's outputs: :func:`fingerprint` (config, inputs and the source the
stage depends on, :func:`stage_sources`), :func:`versions` and :func:`write_provenance`."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any, Iterable

import ahmpc
from ahmpc.config import Config, to_dict
from ahmpc.runtime.files import atomic_file


def stage_sources(stage: str | None) -> list[Path]:
    """The package's source files a stage depends on: its ``src/ahmpc`` dependencies in the
    project's ``dvc.yaml`` (a folder: every ``.py`` below it), so that a change elsewhere in
    the package (the report code, a tool) keeps the stage's finished jobs; that list covers the
    import closure of the stage's module (``tests/test_dvc_deps.py``). Without a stage name, a
    ``dvc.yaml`` beside the package's ``src/`` or the stage in it: every source file."""
    package = Path(ahmpc.__file__).parent
    every = sorted(package.rglob("*.py"))
    dvc_yaml = package.parent.parent / "dvc.yaml"
    if stage is None or package.parent.name != "src" or not dvc_yaml.is_file():
        return every
    import yaml

    deps = (yaml.safe_load(dvc_yaml.read_text()).get("stages", {}).get(stage) or {}).get("deps")
    if not deps:
        return every
    files: set[Path] = set()
    for dep in deps:
        path = package.parent.parent / str(dep)
        if path.is_relative_to(package) and path.is_dir():
            files.update(path.rglob("*.py"))
        elif path.is_relative_to(package) and path.is_file():
            files.add(path)
    return sorted(files) or every


def fingerprint(cfg: Config, inputs: Iterable[Path] = (), stage: str | None = None) -> str:
    """Hash of the resolved config, the bytes of the input files (folders: every file) and the
    source the stage depends on (:func:`stage_sources`): a finished job kept in ``.partial``
    is reused only if all are unchanged."""
    h = hashlib.sha256(json.dumps(to_dict(cfg), sort_keys=True, default=str).encode())
    package = Path(ahmpc.__file__).parent
    files = [*(("src", p) for p in stage_sources(stage))]
    for path in inputs:
        path = Path(path)
        files += [("input", p) for p in (sorted(path.rglob("*")) if path.is_dir() else [path]) if p.is_file()]
    for kind, p in files:
        rel = p.relative_to(package) if kind == "src" else p
        h.update(f"{kind}:{rel}:".encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("casadi", "cvxpy", "gymnasium", "stable-baselines3", "torch", "numpy", "pandas", "rerun-sdk"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def git_revision() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_provenance(out_dir: Path, cfg: Config, extra: dict[str, Any] | None = None) -> None:
    """Resolved config, git revision, versions and machine next to a stage's outputs."""
    info = {"config": to_dict(cfg), "git_revision": git_revision(), "versions": versions(),
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count()}, **(extra or {})}
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_file(out_dir / "provenance.json") as tmp:
        tmp.write_text(json.dumps(info, indent=1, default=str))

