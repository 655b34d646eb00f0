"""Every stage's wall time against its floor: ``python -m ahmpc.tools.floor [ROOT]``.

Prints one Markdown row per timing file under ``ROOT/reports/timings/`` (default: the current
folder): wall time (all runs of the stage), floor and ratio wall / floor, the closed-loop steps,
MPC calls, solver runs and SAC gradient steps, and the wall time split into the solver on
successful, failed, fallback and extra-start solves, value-function refits, SAC gradient steps,
the rest of the jobs and the time outside them (each part summed over the workers and divided by
them, so a row's split adds up to its wall time). The numbers are the ones the stage wrote
(:mod:`ahmpc.runtime.floor`); a stage without a floor says why below the table.

A stage that ran where a benchmark it needs was missing (e.g. a solver variant of ``ablations``
measured later with ``python -m ahmpc.tools.bench --solver ...``) gets a second table: its floor
from the work counts it recorded, by the same rule, against the benchmarks now in
``ROOT/reports/bench``. ``--bench DIR`` recomputes every stage's floor that way against the
benchmarks in ``DIR`` instead; the table then names the SIMD extensions of the stage's machine
and of the benchmarks' (a benchmark counts only if it was measured on the stage's machine kind,
CPU model name and SIMD extensions: :func:`ahmpc.runtime.floor.same_machine`), and splits the
ratio in two: the time in the solver (successful and failed solves, fallback, extra starts) over
the floor, and the rest (the per-step work, value-function refits, SAC's gradient steps) over
the floor. The first part is above 1 where solves take longer than the benchmark's median at
their horizon (hard or failed solves, warm starts from another horizon), which no cut of the
per-step work can lower. Nothing is written.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ahmpc.runtime.floor import markdown_table, stage_report, table
from ahmpc.tally import PARTS

# the parts of the wall split spent in the solver (every other part of ahmpc.tally.PARTS is not)
SOLVER_PARTS = tuple(p for p in PARTS if p not in ("refits", "sac_gradient_steps"))


def recomputed(root: Path, bench_dir: Path | None = None) -> list[dict[str, Any]]:
    """``{"stage", "wall s", "floor s", "ratio", "benchmarks"}`` (the table's columns) of every stage whose timing file has
    work counts but no floor, its floor taken from ``root/reports/bench`` now; stages still without
    a benchmark are left out. With ``bench_dir``: every stage with work counts, its floor from the
    benchmarks in ``bench_dir``, and the SIMD extensions of the stage's machine (``stage simd``)
    and of each benchmark file used (``bench simd``), and the wall time in the solver
    (:data:`SOLVER_PARTS`) and the rest, each over the floor (``solver / floor``, ``rest / floor``)."""
    from ahmpc.rollout.records import load_timings

    every = bench_dir is not None
    bench_dir = Path(bench_dir) if every else root / "reports" / "bench"
    out = []
    for timing in load_timings(root):
        data = timing["data"]
        if "work" not in data or (timing["floor_s"] is not None and not every):
            continue
        # stage_report turns a missing benchmark into floor_s None; only the floor is read (cpu_s: unused)
        report = stage_report(data["work"], timing["wall_s"], 0.0, bench_dir, data.get("cpu_model"), data.get("cpu_simd"))
        if report["floor_s"]:
            used = report["floor_basis"]["benchmarks"]
            row = {"stage": timing["stage"], "wall s": timing["wall_s"], "floor s": report["floor_s"],
                   "ratio": report["ratio"], "benchmarks": ", ".join(f"{k}: {v}" for k, v in used.items())}
            if every:
                row["stage simd"] = " ".join(data.get("cpu_simd") or ["not recorded"])
                row["bench simd"] = "; ".join(f"{name}: {_simd(bench_dir / name)}" for name in sorted(set(used.values())))
                solver = sum(data["split"]["wall_s"][p] for p in SOLVER_PARTS)  # written with the work counts
                row["solver / floor"] = solver / report["floor_s"]
                row["rest / floor"] = (timing["wall_s"] - solver) / report["floor_s"]
            out.append(row)
    return out


def _simd(path: Path) -> str:
    import json

    simd = json.loads(path.read_text()).get("machine", {}).get("cpu_simd")
    return " ".join(simd) if simd else "not recorded"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ahmpc.tools.floor", description=__doc__.splitlines()[0])
    ap.add_argument("root", nargs="?", type=Path, default=Path("."), help="project root (holds reports/timings/)")
    ap.add_argument("--bench", type=Path, default=None, metavar="DIR",
                    help="recompute every stage's floor from its recorded work against the benchmarks in DIR")
    args = ap.parse_args(argv)
    timings = args.root / "reports" / "timings"
    if not timings.is_dir():
        raise SystemExit(f"error: {timings}: no timing folder; run a stage first (`dvc repro`)")
    if args.bench is not None and not args.bench.is_dir():
        raise SystemExit(f"error: {args.bench}: no such benchmark folder")
    print(table(args.root))
    later = recomputed(args.root)
    if later:
        print("\nFloors from the benchmarks now in reports/bench (the stage ran without one it needed):\n")
        print("\n".join(markdown_table(later, ("stage", "wall s", "floor s", "ratio", "benchmarks"))))
    if args.bench is not None:
        print(f"\nFloors from the benchmarks in {args.bench}:\n")
        print("\n".join(markdown_table(recomputed(args.root, args.bench),
                                   ("stage", "wall s", "floor s", "ratio", "solver / floor", "rest / floor",
                                    "benchmarks", "stage simd", "bench simd"))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
