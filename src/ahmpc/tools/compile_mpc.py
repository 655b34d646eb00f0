"""Compile the NLP functions of every horizon up front: ``python -m ahmpc.tools.compile_mpc``.

With ``mpc.<system>.jit: true`` each horizon's NLP is compiled on its first use and cached
per machine (:mod:`ahmpc.mpc.compiled`). On a fresh machine that is about 10-20 s per
horizon, which the stages would otherwise pay one at a time, possibly twice when two workers
need the same horizon. This command compiles the libraries of the primary and the fallback
solver of every horizon ``1..N_max`` of the given systems on ``collect.workers`` processes,
longest horizons first, and reports progress; on a filled cache it only checks (a few
seconds). The fallback's library is compiled too although most horizons of the unicycle
never need it: on demand, the cart-pendulum's falling-pole steps made the SAC runs compile
them one by one, two workers sometimes the same one.

It is run by ``make study`` before ``dvc repro`` and is not a DVC stage: its product is the
machine's cache, outside the repository, and a stage that finds a horizon uncached compiles
it itself, so the results never depend on it. Systems with ``jit: false`` are skipped.
"""

from __future__ import annotations

import time

from ahmpc.config import Config
from ahmpc.stages.common import load, parser, pin_threads, run_pool


def _compile(cfg: Config, system: str, horizons: list[int]) -> tuple[str, list[int], float]:
    from ahmpc.mpc import make_mpc

    pin_threads()
    t0 = time.perf_counter()
    mpc = make_mpc(cfg, system)
    for N in horizons:
        mpc.fallback_solver(mpc.ocp(N))  # builds (compiles) both solvers of N
    return system, horizons, time.perf_counter() - t0


def jobs(cfg: Config, systems: list[str], chunk: int = 5) -> list[tuple]:
    """Chunks of horizons per system, longest first (the pool then ends with short jobs)."""
    out = []
    for system in systems:
        if not getattr(cfg.mpc, system).jit:
            print(f"[compile] {system}: jit is false, nothing to compile", flush=True)
            continue
        horizons = list(range(cfg.mpc.horizon_max, 0, -1))
        out += [(cfg, system, horizons[i:i + chunk]) for i in range(0, len(horizons), chunk)]
    return out


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__.splitlines()[0], systems="many").parse_args(argv)
    cfg = load(args)
    t0 = time.perf_counter()
    todo = jobs(cfg, args.systems)
    for system, horizons, wall in run_pool(_compile, todo, cfg.collect.workers, "compile"):
        print(f"[compile] {system} N={horizons[0]}..{horizons[-1]}: {wall:.1f} s", flush=True)
    print(f"[compile] {len(todo)} chunks ready in {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
