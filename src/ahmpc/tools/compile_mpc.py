"""Compile the MPC's NLP libraries up front: ``python -m ahmpc.tools.compile_mpc``.

With ``mpc.<system>.jit: true`` the MPC loads compiled NLP functions from a per-machine
cache (:mod:`ahmpc.mpc.compiled`); what is compiled depends on ``mpc.<system>.jit_scheme``:

* ``stages``: one library per system (every horizon's NLP functions, assembled from the
  per-stage derivatives of :mod:`ahmpc.mpc.stagewise`) serves every horizon and both solvers:
  one job per system (53 s for both on an empty cache, docs/speed_notes.md).
* ``horizon``: one library per horizon and solver (primary and fallback of every horizon
  ``1..N_max``), about 10-20 s of gcc each, on ``collect.workers`` processes, longest
  horizons first. The fallback's libraries are compiled too: the stages build or check both
  solvers' libraries of a horizon at its first use.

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


def _compile(cfg: Config, system: str, horizons: list[int]) -> tuple[str, list[int], float]:
    from ahmpc.mpc import make_mpc

    pin_threads()
    t0 = time.perf_counter()
    mpc = make_mpc(cfg, system)
    if getattr(cfg.mpc, system).jit_scheme == "stages":
        mpc.stage_library()
    else:
        mpc.prepare(horizons)  # builds (or verifies) both solvers' libraries of these horizons
    return system, horizons, time.perf_counter() - t0


def jobs(cfg: Config, systems: list[str], chunk: int = 5) -> list[tuple]:
    """One job per system (``stages``) or chunks of horizons per system, longest first (``horizon``)."""
    out = []
    for system in systems:
        solver = getattr(cfg.mpc, system)
        if not solver.jit:
            print(f"[compile] {system}: jit is false, nothing to compile", flush=True)
        elif solver.jit_scheme == "stages":
            out.append((cfg, system, []))
        else:
            horizons = list(range(cfg.mpc.horizon_max, 0, -1))
            out += [(cfg, system, horizons[i:i + chunk]) for i in range(0, len(horizons), chunk)]
    return out


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__.splitlines()[0], systems="many").parse_args(argv)
    cfg = load(args)
    t0 = time.perf_counter()
    todo = jobs(cfg, args.systems)
    for done, (system, horizons, wall) in enumerate(run_pool(_compile, todo, cfg.collect.workers, "compile"), 1):
        what = f"N={horizons[0]}..{horizons[-1]}" if horizons else "stage library (every horizon)"
        print(f"[compile] {done}/{len(todo)} {system} {what}: {wall:.1f} s", flush=True)
    print(f"[compile] {len(todo)} jobs ready in {time.perf_counter() - t0:.1f} s", flush=True)


if __name__ == "__main__":
    cli(main)
