"""Compile the MPC's NLP libraries up front: ``python -m ahmpc.tools.compile_mpc``.

With ``mpc.<system>.jit: true`` the MPC loads compiled NLP functions from a per-machine
cache (:mod:`ahmpc.mpc.compiled`): one library per system (every horizon's NLP functions,
assembled from the per-stage derivatives of :mod:`ahmpc.mpc.stagewise`) serves every
horizon and both solvers; one job per system (53 s for both on an empty cache,
docs/performance.md).

Progress per job and the total wall time are printed; on a filled cache it only verifies
the checksums (seconds). It is run by ``make study`` before ``dvc repro`` and is not a DVC
stage: its product is the machine's cache, outside the repository, and a stage that finds a
library missing builds it itself, so the results never depend on it. Systems with
``jit: false`` are skipped.
"""

from __future__ import annotations

import time

from ahmpc.config import Config
from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.signals import pin_threads


def _compile(cfg: Config, system: str) -> tuple[str, float]:
    from ahmpc.mpc import make_mpc

    pin_threads()
    t0 = time.perf_counter()
    make_mpc(cfg, system)  # builds (or verifies) the system's library
    return system, time.perf_counter() - t0


def jobs(cfg: Config, systems: list[str]) -> list[tuple]:
    """One job per system with ``jit: true``."""
    out = []
    for system in systems:
        if getattr(cfg.mpc, system).jit:
            out.append((cfg, system))
        else:
            print(f"[compile] {system}: jit is false, nothing to compile", flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__.splitlines()[0], systems="many").parse_args(argv)
    cfg = load(args)
    t0 = time.perf_counter()
    todo = jobs(cfg, args.systems)
    for done, (system, wall) in enumerate(run_pool(_compile, todo, cfg.collect.workers, "compile"), 1):
        print(f"[compile] {done}/{len(todo)} {system} library (every horizon): {wall:.1f} s", flush=True)
    print(f"[compile] {len(todo)} jobs ready in {time.perf_counter() - t0:.1f} s", flush=True)


if __name__ == "__main__":
    cli(main)
