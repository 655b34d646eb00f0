"""Every stage's wall time against its floor: ``python -m ahmpc.tools.floor [ROOT]``.

Prints one Markdown row per timing file under ``ROOT/reports/timings/`` (default: the current
folder): wall time (all runs of the stage), floor and ratio wall / floor, the closed-loop steps,
MPC calls, solver runs and SAC gradient steps, and the wall time split into the solver on
successful, failed, fallback and extra-start solves, value-function refits, SAC gradient steps,
the rest of the jobs and the time outside them (each part summed over the workers and divided by
them, so a row's split adds up to its wall time). The numbers are the ones the stage wrote
(:mod:`ahmpc.runtime.floor`); a stage without a floor says why below the table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ahmpc.runtime.floor import table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ahmpc.tools.floor", description=__doc__.splitlines()[0])
    ap.add_argument("root", nargs="?", type=Path, default=Path("."), help="project root (holds reports/timings/)")
    args = ap.parse_args(argv)
    timings = args.root / "reports" / "timings"
    if not timings.is_dir():
        raise SystemExit(f"error: {timings}: no timing folder; run a stage first (`dvc repro`)")
    print(table(args.root))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
