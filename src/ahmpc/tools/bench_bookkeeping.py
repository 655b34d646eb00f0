"""Benchmark of two parts of a stage's work outside the solver: ``python -m ahmpc.tools.bench_bookkeeping``.

Each part times the study's code against the definition it computes, side by side in one
process and **interleaved** (rounds, both in every round, in a rotating order), so a change of
machine load hits both alike; both give the same result, which the benchmark checks:

* ``refit``: one :meth:`ahmpc.value_function.ValueFunctionLearner.fit` of each system's value
  function (``value_function`` of ``params.yaml``: its sweeps, structure, solver, Polyak step) on
  a buffer of ``--sizes`` transitions, against the definition computed from scratch (the
  buffer's lists as arrays, then every sweep :func:`~ahmpc.value_function.n_step_targets` with
  the fit so far and :func:`~ahmpc.value_function.fit_quadratic`, then
  :func:`~ahmpc.value_function.polyak_average`). ``same_theta``: the two fits equal bit for bit.
  The transitions are synthetic (Gaussian ``z`` scaled per coordinate, a quadratic stage cost,
  episodes of the system's ``max_steps``): a fit's cost depends on the buffer's size and ``nz``,
  not on where the transitions came from.
* ``record``: :func:`ahmpc.logging.rerun.record_episode` (every entity's rows sent in columns)
  against :func:`row_logged` (one ``log`` call per value and step, what the columns stand for),
  on the steps of one episode of the system's ``max_steps`` at horizon ``--horizon`` with
  synthetic predictions (:func:`synthetic_steps`), in milliseconds per step.
  ``same_rows``: every entity's rows read back from both files are equal
  (:func:`~ahmpc.logging.rerun.read_entity_rows`).

Output: a table on stdout and ``reports/bench/<machine kind>/bookkeeping.json``
(:mod:`ahmpc.tools.machine_kind`)::

    {"machine": {...}, "settings": {...}, "rows": [{"system", "part", "size", "candidate", "n",
     "median_ms", "p10_ms", "p90_ms", "ratio_to_definition", "same_result"}]}

``ratio_to_definition`` is the definition's median over the candidate's (> 1: faster). The
machine may be shared: read ratios, not absolute times.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ahmpc.config import SYSTEMS, Config, load_config
from ahmpc.tools.bench import machine_info
from ahmpc.tools.machine_kind import default_path

DEFAULT_SIZES = (10_000, 30_000, 100_000)
DEFAULT_ROUNDS = 7
DEFAULT_HORIZON = 20


def synthetic_steps(plant: Any, seed: int, horizons: list[int]) -> list[dict]:
    """One step per horizon in ``horizons``, as the runner frames a step for a recording: the
    plant stepped at the middle of its input bounds from ``reset(seed)``, predictions the state
    plus Gaussian noise, random costs."""
    rng = np.random.default_rng(seed)
    plant.reset(seed=seed)
    steps = []
    u = (plant.action_space.low + plant.action_space.high) / 2
    for t, N in enumerate(horizons):
        x, P = plant.x.copy(), plant.mpc_parameters(N)
        x_pred = x + 0.01 * rng.normal(size=(N + 1, plant.model.nx))
        plant.step(u)
        steps.append({"t": t, "x": x, "u": u, "N": N, "stage_cost": float(rng.random()),
                      "cost_performance": float(rng.random()), "cost_computation": 0.01 * N, "cost_constraint": 0.0,
                      "solve_time_s": 1e-3 * (1 + N), "success": t != 3, "drawing": plant.recording_frame(x, x_pred, P)})
    return steps


def row_logged(path: Path, scene: Any, steps: list[dict]) -> Path:
    """``steps`` written with one ``log`` call per value and step: the rows the columns of
    :func:`ahmpc.logging.rerun.record_episode` stand for (its per-step entities only)."""
    import rerun as rr

    from ahmpc.logging import rerun as recording

    stream = rr.RecordingStream("reference", make_default=False, make_thread_default=False)
    stream.set_log_tick_enabled(False)
    stream.set_log_time_enabled(False)
    stream.save(path)
    for step in steps:
        stream.set_time("step", sequence=step["t"])
        for entity, value in recording._step_values(scene, step):
            stream.log(entity, rr.Scalars([value]) if isinstance(value, float) else recording._archetype(value))
    stream.flush()
    stream.disconnect()
    return Path(path)


def synthetic_buffer(learner: Any, size: int, episode_steps: int, seed: int) -> None:
    """``size`` transitions appended to ``learner`` without refitting (see the module doc)."""
    rng = np.random.default_rng(seed)
    scale = 1.0 + rng.random(learner.nz) * 4.0
    for i in range(size):
        z = rng.normal(size=learner.nz) * scale
        learner.add(z, float(z @ z * 0.1 + rng.random()), 0.9 * z + 0.05 * rng.normal(size=learner.nz),
                    terminated=False, episode_end=(i + 1) % episode_steps == 0, refit=False)


def refit_definition(learner: Any, previous: Any) -> Any:
    """The refit of ``learner`` computed from scratch from its lists (see the module doc), from
    the fit ``previous``; not stored."""
    from ahmpc.value_function import fit_quadratic, n_step_targets, polyak_average

    cfg = learner.cfg
    z = np.array(learner._z, dtype=np.float64)
    l = np.array(learner._l, dtype=np.float64)
    z_next = np.array(learner._z_next, dtype=np.float64)
    terminated = np.array(learner._terminated, dtype=bool)
    episode_end = np.array(learner._episode_end, dtype=bool)
    tv = np.array(learner._terminal_value, dtype=np.float64) if cfg.violation == "penalty" else None
    vf = previous
    for _ in range(cfg.iterations):
        y = n_step_targets(l, z_next, terminated, episode_end, learner.gamma, cfg.n_step, vf, tv)
        vf = fit_quadratic(z, y, cfg.ridge, cfg.solver, cfg.structure, learner.anchor, cfg.lower_bound)
    return vf if learner.n_fits == 0 else polyak_average(previous, vf, cfg.polyak)


def interleaved(candidates: dict[str, Callable[[], Any]], rounds: int) -> tuple[dict[str, list[float]], dict[str, Any]]:
    """Seconds of every call of every candidate over ``rounds`` rounds (one call each per round,
    order rotated), after one untimed warm-up call each; and each candidate's last result."""
    names = list(candidates)
    results = {n: candidates[n]() for n in names}
    times: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        for n in names[r % len(names):] + names[:r % len(names)]:
            t0 = time.perf_counter()
            results[n] = candidates[n]()
            times[n].append(time.perf_counter() - t0)
    return times, results


def _rows(system: str, part: str, size: int, times: dict[str, list[float]], per: float, same: bool) -> list[dict]:
    ms = {n: 1e3 * np.asarray(t) / per for n, t in times.items()}
    ref = float(np.median(ms["definition"]))
    return [{"system": system, "part": part, "size": size, "candidate": n, "n": len(v),
             "median_ms": float(np.median(v)), "p10_ms": float(np.percentile(v, 10)),
             "p90_ms": float(np.percentile(v, 90)), "ratio_to_definition": ref / float(np.median(v)),
             "same_result": same} for n, v in ms.items()]


def bench_refit(cfg: Config, system: str, sizes: list[int], rounds: int) -> list[dict]:
    from ahmpc.systems import make_model
    from ahmpc.value_function import ValueFunctionLearner

    model = make_model(cfg, system)
    episode_steps = getattr(cfg, system).max_steps
    rows = []
    for size in sizes:
        learner = ValueFunctionLearner.for_model(model, cfg)
        synthetic_buffer(learner, size, episode_steps, seed=size)
        learner.fit()  # a first fit: the timed ones take the Polyak step, as refits in a run do
        previous = learner.vf

        def study() -> Any:  # the learner's refit from the same previous fit every time
            learner.vf = previous
            return learner.fit()

        times, results = interleaved({"study": study, "definition": lambda: refit_definition(learner, previous)}, rounds)
        same = bool(np.array_equal(results["study"].theta, results["definition"].theta))
        rows += _rows(system, "refit", size, times, 1.0, same)
        print(f"[bench_bookkeeping] {system} refit of {size} transitions: done", flush=True)
    return rows


def bench_record(cfg: Config, system: str, horizon: int, rounds: int) -> list[dict]:
    from ahmpc.envs import make_plant
    from ahmpc.logging.rerun import read_entity_rows, record_episode

    plant = make_plant(cfg, system)
    T = getattr(cfg, system).max_steps
    steps = synthetic_steps(plant, 0, [horizon] * T)
    scene = plant.recording_scene()
    with tempfile.TemporaryDirectory() as tmp:
        columns, rows_file = Path(tmp) / "columns.rrd", Path(tmp) / "rows.rrd"
        times, _ = interleaved({"study": lambda: record_episode(columns, scene, steps),
                                "definition": lambda: row_logged(rows_file, scene, steps)}, rounds)
        written = read_entity_rows(columns)
        same = {e: r for e, r in written.items() if e in read_entity_rows(rows_file)} == read_entity_rows(rows_file)
    print(f"[bench_bookkeeping] {system} recording of {T} steps: done", flush=True)
    return _rows(system, "record", T, times, float(T), bool(same))


def table(rows: list[dict]) -> str:
    lines = [f"{'system':<20} {'part':<7} {'size':>7} {'candidate':<11} {'median ms':>10} {'p10':>9} {'p90':>9} "
             f"{'x':>6} same"]
    for r in rows:
        lines.append(f"{r['system']:<20} {r['part']:<7} {r['size']:>7} {r['candidate']:<11} {r['median_ms']:>10.3f} "
                     f"{r['p10_ms']:>9.3f} {r['p90_ms']:>9.3f} {r['ratio_to_definition']:>6.2f} {r['same_result']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m ahmpc.tools.bench_bookkeeping", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="JSON output file (default: reports/bench/<machine kind>/bookkeeping.json)")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"), help="params file")
    ap.add_argument("--systems", nargs="+", choices=SYSTEMS, default=list(SYSTEMS), help="systems to benchmark")
    ap.add_argument("--parts", nargs="+", choices=("refit", "record"), default=["refit", "record"], help="what to time")
    ap.add_argument("--sizes", nargs="+", type=int, default=list(DEFAULT_SIZES), help="refit: buffer sizes")
    ap.add_argument("--horizon", type=int, default=DEFAULT_HORIZON, help="record: the steps' horizon")
    ap.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS, help="timed calls of each candidate")
    args = ap.parse_args(argv)
    if args.rounds < 1 or any(s < 1 for s in args.sizes):
        ap.error("--rounds and --sizes must be positive")
    cfg = load_config(args.params)
    machine = machine_info()
    rows = []
    for system in args.systems:
        if "refit" in args.parts:
            rows += bench_refit(cfg, system, args.sizes, args.rounds)
        if "record" in args.parts:
            rows += bench_record(cfg, system, args.horizon, args.rounds)
    print(table(rows))
    args.out = args.out or default_path("bookkeeping")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    settings = {"sizes": args.sizes, "horizon": args.horizon, "rounds": args.rounds, "params": str(args.params)}
    args.out.write_text(json.dumps({"machine": machine, "settings": settings, "rows": rows}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
