"""Stage ``collect_fixed_horizon``: 15k-step data and a value function per fixed horizon.

Writes ``data/fixed/<system>/N<N>/{transitions.parquet, value_function.json, summary.json}``
and ``reports/fixed/<system>_collection.csv``. Horizons run on ``collect.workers``
processes (dvc runs stages one at a time, so the parallelism lives inside the stage).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

from ahmpc.collect import collect_fixed_horizon
from ahmpc.config import Config
from ahmpc.stages.common import Timer, load, parser, pin_threads, run_pool, write_json, write_provenance


def _job(cfg: Config, system: str, N: int, out: str) -> dict:
    pin_threads()
    result = collect_fixed_horizon(cfg, system, N)
    d = Path(out) / f"N{N}"
    d.mkdir(parents=True, exist_ok=True)
    result.transitions.to_parquet(d / "transitions.parquet")
    result.value_function.save(d / "value_function.json")
    write_json(d / "summary.json", result.summary)
    print(f"[collect {system}] N={N}: {result.summary}", flush=True)
    return result.summary


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="one").parse_args(argv)
    cfg = load(args)
    root = Path(args.root)
    out = root / "data" / "fixed" / args.system
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    with Timer(root, f"collect_fixed_horizon_{args.system}"):
        # longest horizons first so the two workers finish together
        horizons = sorted(cfg.collect.horizons, reverse=True)
        summaries = run_pool(_job, [(cfg, args.system, N, str(tmp)) for N in horizons], cfg.collect.workers,
                             f"collect {args.system}")
        write_provenance(tmp, cfg)
        shutil.rmtree(out, ignore_errors=True)
        tmp.rename(out)  # nothing half-written is left under the final name
        table = pd.DataFrame(summaries).sort_values("N")
        (root / "reports" / "fixed").mkdir(parents=True, exist_ok=True)
        table.to_csv(root / "reports" / "fixed" / f"{args.system}_collection.csv", index=False)
        print(table.to_string(index=False))


if __name__ == "__main__":
    main()
