"""Helpers shared by the stage CLIs: arguments, provenance, progress, worker pools."""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable, Iterable

from ahmpc.config import Config, load_config, to_dict


def pin_threads() -> None:
    """One thread per process: BLAS/OpenMP/torch threads contend badly on 2 shared cores."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def parser(description: str, systems: str | None = None) -> argparse.ArgumentParser:
    """Common stage arguments; ``systems="one"`` adds ``--system``, ``"many"`` adds ``--systems``."""
    from ahmpc.config import SYSTEMS

    p = argparse.ArgumentParser(description=description)
    p.add_argument("--params", default="params.yaml", help="params file (default: params.yaml)")
    p.add_argument("--root", default=".", help="project root holding data/ and reports/")
    if systems == "one":
        p.add_argument("--system", required=True, choices=list(SYSTEMS))
    elif systems == "many":
        p.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    return p


def load(args: argparse.Namespace) -> Config:
    return load_config(args.params)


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
    out_dir.mkdir(parents=True, exist_ok=True)
    info = {"config": to_dict(cfg), "git_revision": git_revision(), "versions": versions(),
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count()}, **(extra or {})}
    (out_dir / "provenance.json").write_text(json.dumps(info, indent=1, default=str))


def write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=float))
    tmp.replace(path)


def run_pool(fn: Callable, jobs: Iterable[tuple], workers: int, label: str) -> list[Any]:
    """Run ``fn(*job)`` for every job on ``workers`` processes (one thread each), in order."""
    jobs = list(jobs)
    t0 = time.perf_counter()
    if workers <= 1 or len(jobs) <= 1:
        results = []
        for i, job in enumerate(jobs):
            results.append(fn(*job))
            print(f"[{label}] {i + 1}/{len(jobs)} done ({time.perf_counter() - t0:.0f} s)", flush=True)
        return results
    with ProcessPoolExecutor(max_workers=workers, initializer=pin_threads) as pool:
        futures = [pool.submit(fn, *job) for job in jobs]
        results = []
        for i, fut in enumerate(futures):
            results.append(fut.result())
            print(f"[{label}] {i + 1}/{len(jobs)} collected ({time.perf_counter() - t0:.0f} s)", flush=True)
    return results


class Timer:
    """Wall time of a stage, written to ``reports/timings/<stage>.json``."""

    def __init__(self, root: Path, stage: str):
        self.path = Path(root) / "reports" / "timings" / f"{stage}.json"
        self.stage = stage

    def __enter__(self) -> "Timer":
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            write_json(self.path, {"stage": self.stage, "wall_s": time.perf_counter() - self.t0,
                                   "cpus": os.cpu_count(), "platform": platform.platform()})
