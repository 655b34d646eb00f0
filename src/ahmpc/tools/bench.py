"""Benchmark of the variable-horizon MPC in closed loop: ``python -m ahmpc.tools.bench``.

Warm closed-loop episodes of the horizon env (the study's one closed loop,
:func:`ahmpc.rollout.runner.closed_loop`) on both systems, the same episodes for every
horizon (reset seeds from ``test.seed`` through :mod:`ahmpc.seeding`, purpose ``bench``),
for fixed horizons ``N in {5, 10, 20, 30, 50}`` and for a *switching* run in which the horizon is redrawn uniformly in ``[1, N_max]`` every step (what an RL horizon policy does to
the warm start). Timed is ``env.last_record.solve_time_s`` of every solve, i.e. the whole MPC call
(all attempts and every start of a multi-start, parameter packing and warm-start shifting); excluded are

* building the NLPs (every horizon used is built before the clock starts: the solve record's
  wall time would otherwise include the build on first use of an ``N``), and
* the first solve of every episode (a cold start).

Threads are pinned to one (``import ahmpc`` sets ``OMP_NUM_THREADS=1`` etc. unless set; the
Makefile exports it too). No torch is imported.

Output: a table on stdout and ``reports/bench/<machine kind>/mpc.json``
(:mod:`ahmpc.tools.machine_kind`; a variant of the solver options is written beside it as
``mpc_<solver>.json``, ``mpc_vm.json`` or ``mpc_<solver>_vm.json`` unless ``--out`` is given)::

    {"machine": {...}, "versions": {...}, "settings": {...}, "build_s": {...},
     "rows": [{"system", "mode", "N", "solves", "median_ms", "p90_ms",
               "iterations_median", "success_rate", ...}]}

``N`` is null in the switching rows; ``solver_median_ms`` is the solver's own wall time
(``t_wall_total``), the rest of ``median_ms`` is the Python/CasADi overhead of the call.
``profile_ms`` splits the solver's time (medians, single-start solves by the primary solver): the NLP
functions CasADi evaluates (``nlp_hess_l``, ``nlp_jac_g``, ...) and ``solver_internal``,
the solver's own work (factorisations, line search).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ahmpc.agents import FixedHorizon
from ahmpc.config import SYSTEMS, Config, load_config, with_solver_options
from ahmpc.envs.horizon import HorizonEnv, make_horizon_env
from ahmpc.rollout.runner import RandomHorizon, closed_loop
from ahmpc.runtime.provenance import versions
from ahmpc.runtime.timing import cpu_info
from ahmpc.seeding import episode_seeds, seed_sequence
from ahmpc.tools.machine_kind import default_path

DEFAULT_EPISODES = 5


def bench_horizons(cfg: Config) -> tuple[int, ...]:
    """The fixed horizons measured by default: ``N = 1`` and the grid ``collect.horizons``, so that
    a stage's floor (:mod:`ahmpc.runtime.floor`) interpolates every ``N`` in ``1..N_max`` between
    measured horizons."""
    return tuple(sorted({1, *cfg.collect.horizons}))


def bench_seeds(seed: int, system: str, episodes: int) -> tuple[list[int], np.random.Generator]:
    """Reset seeds of the benchmark episodes (the same for every horizon) and the generator of
    the switching run's horizons, from the root ``seed`` (default ``test.seed`` of params.yaml)
    through :mod:`ahmpc.seeding` (purposes ``bench`` and ``bench-switching``)."""
    return (episode_seeds(seed_sequence(seed, "bench", system), episodes),
            np.random.default_rng(seed_sequence(seed, "bench-switching", system)))


def machine_info() -> dict[str, Any]:
    cpu_model, cpu_simd = cpu_info()
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count()
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "machine": platform.machine(),
        "cpu_model": cpu_model,
        "cpu_simd": cpu_simd,
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "python": platform.python_version(),
        "threads": {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")},
    }


def run_episodes(env: HorizonEnv, seeds: list[int], horizon: int | None,
                 rng: np.random.Generator | None = None) -> dict[str, Any]:
    """Closed-loop episodes, one per reset seed; returns the per-solve samples (cold first solves left out).

    ``horizon=None`` redraws ``N ~ U{1..N_max}`` from ``rng`` every step.
    """
    times, solver_times, iters, success, fallback, statuses, starts = [], [], [], [], [], [], []
    parts: dict[str, list[float]] = {k: [] for k in PROFILE_KEYS}
    violations = goals = steps = 0
    performance = 0.0  # closed-loop performance cost summed over all steps (a solver must not change it)
    policy = FixedHorizon(horizon) if horizon is not None else RandomHorizon(rng, env.horizon_max)
    for step in closed_loop(env, policy, seeds=seeds):
        info, rec = step.info, step.record
        steps += 1
        performance += info["cost_performance"]
        if step.k > 0:
            times.append(rec.solve_time_s)
            solver_times.append(rec.solver_time_s)
            iters.append(info["iterations"])
            success.append(info["success"])
            fallback.append(info["fallback_used"])
            statuses.append(rec.status)
            starts.append(rec.starts_tried)
            if not info["fallback_used"] and rec.starts_tried == 1:  # the primary solver's own timing breakdown
                stats = env.mpc.ocp(rec.N).solvers["primary"].stats()
                for k in PROFILE_KEYS:
                    parts[k].append(float(stats.get(f"t_wall_{k}", np.nan)))
        if step.done:
            violations += bool(info["violation"])
            goals += bool(info["goal_reached"])
    return {"times": np.array(times), "solver_times": np.array(solver_times), "iterations": np.array(iters), "success": np.array(success, bool),
            "fallback": np.array(fallback, bool), "statuses": statuses, "starts": np.array(starts), "violations": violations, "goals": goals, "steps": steps,
            "performance_per_episode": performance / len(seeds), "parts": {k: np.array(v) for k, v in parts.items()}}


PROFILE_KEYS = ("total", "nlp_hess_l", "nlp_jac_g", "nlp_grad_f", "nlp_f", "nlp_g")


def _profile(parts: dict[str, np.ndarray]) -> dict[str, float] | None:
    if not parts["total"].size:
        return None
    functions = sum(parts[k] for k in PROFILE_KEYS[1:])
    out = {k: float(np.nanmedian(1e3 * parts[k])) for k in PROFILE_KEYS[1:]}
    out["solver_internal"] = float(np.nanmedian(1e3 * (parts["total"] - functions)))
    return out


def summarise(system: str, mode: str, N: int | None, episodes: int, s: dict[str, Any]) -> dict[str, Any]:
    n = int(s["times"].size)
    ms = 1e3 * s["times"]
    return {
        "system": system,
        "mode": mode,
        "N": N,
        "solves": n,
        "median_ms": float(np.median(ms)) if n else None,
        "p90_ms": float(np.percentile(ms, 90)) if n else None,
        "mean_ms": float(np.mean(ms)) if n else None,
        # the solver's own t_wall_total: the rest of median_ms is packing, shifting and CasADi call overhead
        "solver_median_ms": float(np.median(1e3 * s["solver_times"])) if n else None,
        "iterations_median": float(np.median(s["iterations"])) if n else None,
        # where the solver's time goes (medians over solves, ms): the NLP functions CasADi
        # evaluates, and the solver's own linear algebra (t_wall_total minus those)
        "profile_ms": _profile(s["parts"]),
        "success_rate": float(np.mean(s["success"])) if n else None,
        "fallback_rate": float(np.mean(s["fallback"])) if n else None,
        # initial guesses solved per step (multi-start, SolverConfig.starts): all are in the times
        "starts_mean": float(np.mean(s["starts"])) if n else None,
        # why the failed solves failed: the status of their last attempt (IPOPT's
        # Infeasible_Problem_Detected certifies a locally infeasible NLP)
        "failure_statuses": dict(Counter(st for st, ok in zip(s["statuses"], s["success"]) if not ok)),
        "episodes": episodes,
        "steps": s["steps"],
        "violations": s["violations"],
        "goals_reached": s["goals"],
        "performance_per_episode": s["performance_per_episode"],
    }


def run(cfg: Config, episodes: int = DEFAULT_EPISODES, seed: int | None = None,
        horizons: tuple[int, ...] | None = None, systems: tuple[str, ...] = SYSTEMS,
        log=print) -> dict[str, Any]:
    """The whole benchmark; returns the JSON-able result (``seed``: default ``cfg.test.seed``)."""
    seed = cfg.test.seed if seed is None else seed
    horizons = bench_horizons(cfg) if horizons is None else tuple(horizons)
    load_before = os.getloadavg()  # a shared machine's load inflates every median
    rows, build_s = [], {}
    for system in systems:
        env = make_horizon_env(cfg, system)
        t0 = time.perf_counter()
        for N in range(1, env.horizon_max + 1):  # the switching run uses every horizon
            env.mpc.ocp(N)
        build_s[system] = time.perf_counter() - t0
        log(f"{system}: built {env.horizon_max} NLPs in {build_s[system]:.1f} s")
        seeds, rng = bench_seeds(seed, system, episodes)
        for N in horizons:
            rows.append(summarise(system, "fixed", N, episodes, run_episodes(env, seeds, N)))
            log(_format_row(rows[-1]))
        rows.append(summarise(system, "switching", None, episodes, run_episodes(env, seeds, None, rng)))
        log(_format_row(rows[-1]))
    return {
        "machine": machine_info() | {"loadavg_before": load_before, "loadavg_after": os.getloadavg()},
        "versions": versions(),
        "settings": {"episodes": episodes, "seed": seed, "horizons": list(horizons),
                     "switching": f"N ~ U{{1..{cfg.mpc.horizon_max}}} every step",
                     "timed": "SolveRecord.solve_time_s (whole MPC call); NLP builds and each episode's first solve excluded",
                     "solvers": {s: {"solver": getattr(cfg.mpc, s).solver, "fallback": getattr(cfg.mpc, s).fallback,
                                     "jit": getattr(cfg.mpc, s).jit, "starts": getattr(cfg.mpc, s).starts,
                                     "starts_mode": getattr(cfg.mpc, s).starts_mode}
                                 for s in systems}},
        "build_s": build_s,
        "torch_imported": "torch" in sys.modules,
        "rows": rows,
    }


HEADER = (f"{'system':<20} {'mode':<9} {'N':>3} {'solves':>6} {'median ms':>9} {'p90 ms':>7} {'solver ms':>9} "
          f"{'hess ms':>7} {'jac ms':>6} {'intern ms':>9} {'iter':>5} {'success':>7} {'viol':>4}")


def _format_row(r: dict[str, Any]) -> str:
    N = "-" if r["N"] is None else str(r["N"])
    med = "nan" if r["median_ms"] is None else f"{r['median_ms']:.2f}"
    p90 = "nan" if r["p90_ms"] is None else f"{r['p90_ms']:.2f}"
    sol = "nan" if r["solver_median_ms"] is None else f"{r['solver_median_ms']:.2f}"
    it = "nan" if r["iterations_median"] is None else f"{r['iterations_median']:.0f}"
    ok = "nan" if r["success_rate"] is None else f"{r['success_rate']:.3f}"
    prof = r["profile_ms"] or {}
    hess, jac, internal = (f"{prof[k]:.2f}" if k in prof else "nan" for k in ("nlp_hess_l", "nlp_jac_g", "solver_internal"))
    return (f"{r['system']:<20} {r['mode']:<9} {N:>3} {r['solves']:>6} {med:>9} {p90:>7} {sol:>9} "
            f"{hess:>7} {jac:>6} {internal:>9} {it:>5} {ok:>7} {r['violations']:>4}")


def table(result: dict[str, Any]) -> str:
    return "\n".join([HEADER, *(_format_row(r) for r in result["rows"])])


def variant_name(cfg: Config, systems: Iterable[str]) -> str:
    """The benchmark file's name for the solver options ``cfg`` gives ``systems`` (what the file's
    ``settings.solvers`` records): ``mpc`` for fatrop on compiled NLP functions, else the other
    primary solvers and ``vm`` where CasADi's VM evaluates the NLP (``mpc_ipopt``, ``mpc_vm``,
    ``mpc_ipopt_vm``)."""
    options = [getattr(cfg.mpc, s) for s in systems]
    solvers = sorted({o.solver for o in options} - {"fatrop"})
    return "_".join(["mpc", *solvers, *(["vm"] if not all(o.jit for o in options) else [])])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m ahmpc.tools.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="JSON output file (default: reports/bench/<machine kind>/mpc[_<variant>].json)")
    ap.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per system and horizon")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"), help="params file")
    ap.add_argument("--seed", type=int, default=None, help="root seed of the episodes (default: test.seed of the params file)")
    ap.add_argument("--jit", action=argparse.BooleanOptionalAction, default=None,
                    help="compiled NLP functions on both systems (--jit) or CasADi's VM (--no-jit) instead "
                         "of params.yaml's mpc.<system>.jit; build_s includes compiling uncached horizons")
    ap.add_argument("--horizons", nargs="+", type=int, default=None,
                    help="fixed horizons to measure (default: 1 and collect.horizons of the params file)")
    ap.add_argument("--systems", nargs="+", choices=SYSTEMS, default=list(SYSTEMS), help="systems to benchmark")
    ap.add_argument("--solver", choices=("fatrop", "ipopt"), default=None,
                    help="primary solver of both systems instead of params.yaml's")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    cfg = load_config(args.params)
    if args.horizons and not all(1 <= N <= cfg.mpc.horizon_max for N in args.horizons):
        ap.error(f"--horizons must lie in 1..{cfg.mpc.horizon_max} (mpc.horizon_max of {args.params})")
    override = {} if args.jit is None else {"jit": args.jit}
    if args.solver:
        override["solver"] = args.solver
    if override:  # a variant: both systems changed
        cfg = with_solver_options(cfg, SYSTEMS, **override)
    if args.out is None:
        args.out = default_path(variant_name(cfg, args.systems))
    t0 = time.perf_counter()
    result = run(cfg, episodes=args.episodes, seed=args.seed, systems=tuple(args.systems), horizons=args.horizons,
                 log=lambda s: print(s, flush=True))
    result["total_s"] = time.perf_counter() - t0
    print()
    print(table(result))
    print(f"\ntotal {result['total_s']:.0f} s; machine: {result['machine']['platform']}, "
          f"{result['machine']['cpus_usable']} usable CPUs; casadi {result['versions']['casadi']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
