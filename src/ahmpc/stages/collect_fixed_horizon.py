"""Stage ``collect_fixed_horizon``: 15k-step data and a value function per fixed horizon.

Writes ``data/fixed/<system>/N<N>/{transitions.parquet, value_function.json, summary.json}``
and ``reports/fixed/<system>_collection.csv``. Horizons run on ``collect.workers``
processes (dvc runs stages one at a time, so the parallelism lives inside the stage), or
as Ray tasks (``workers.backend``). Each finished horizon is kept in
``data/fixed/<system>.partial/`` and not recomputed by a rerun with the same config and code.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ahmpc.collect import collect_fixed_horizon
from ahmpc.config import Config
from ahmpc.evaluation.records import Records
from ahmpc.stages.common import (Partial, Timer, atomic_file, cli, fingerprint, in_scratch, load, parser,
                                 pin_threads, run_pool, write_json, write_provenance)


def _collect(folder: Path, cfg: Config, system: str, N: int) -> dict:
    result = collect_fixed_horizon(cfg, system, N)
    result.transitions.to_parquet(folder / "transitions.parquet")
    result.value_function.save(folder / "value_function.json")
    write_json(folder / "summary.json", result.summary)
    print(f"[collect {system}] N={N}: {result.summary}", flush=True)
    return result.summary


def _job(cfg: Config, system: str, N: int) -> tuple[dict, dict[str, bytes]]:
    pin_threads()
    return in_scratch(_collect, cfg, system, N)


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="one").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    partial = Partial(records.fixed_dir(args.system), fingerprint(cfg))
    # longest horizons first so the two workers finish together
    horizons = sorted(cfg.collect.horizons, reverse=True)
    todo = [N for N in horizons if not partial.done(f"N{N}")]
    if len(todo) < len(horizons):
        print(f"[collect {args.system}] resuming: {len(horizons) - len(todo)} horizons kept in {partial.path}")
    with Timer(args.root, f"collect_fixed_horizon_{args.system}"):
        run_pool(_job, [(cfg, args.system, N) for N in todo], cfg.collect.workers, f"collect {args.system}",
                 cfg.workers.backend, on_done=lambda i, result: partial.finish(f"N{todo[i]}", result[1]))
        summaries = [json.loads((partial.job(f"N{N}") / "summary.json").read_text()) for N in horizons]
        write_provenance(partial.path, cfg)
        partial.publish()  # nothing half-written is left under the final name
        table = pd.DataFrame(summaries).sort_values("N")
        with atomic_file(records.collection_table(args.system)) as tmp:
            table.to_csv(tmp, index=False)
        print(table.to_string(index=False))


if __name__ == "__main__":
    cli(main)
