"""Stage ``collect_fixed_horizon``: 15k-step data and a value function per fixed horizon and replicate.

``collect.replicates`` independent collections per horizon: replicate ``r`` runs the same
collection from the root seed ``replicate_seed(collect.seed, r)`` (:mod:`ahmpc.seeding`;
replicate 0 is ``collect.seed`` itself, the collection from before replicates existed).
Writes ``data/fixed/<system>/r<r>/N<N>/{transitions.parquet, value_function.json, summary.json}``
(:meth:`Records.fixed_horizon_dir`), the value functions again under
``models/<system>/fixed/r<r>/N<N>/value_function.json`` (kept in git: what the evaluations read)
and ``reports/fixed/<system>_collection.csv`` (one row per replicate and horizon). Jobs run on ``collect.workers`` processes (dvc runs stages one at a
time, so the parallelism lives inside the stage), or as Ray tasks (``workers.backend``). Each
finished (replicate, horizon) is kept in ``data/fixed/<system>.partial/`` and not recomputed
by a rerun with the same config and code.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ahmpc.collect import collect_fixed_horizon, replicate_config
from ahmpc.config import Config
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.files import atomic_file, in_scratch, replace_dir_with_files, write_json
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.provenance import fingerprint, write_provenance
from ahmpc.runtime.resume import Partial
from ahmpc.runtime.signals import pin_threads
from ahmpc.runtime.timing import Timer


def _collect(folder: Path, cfg: Config, system: str, N: int, replicate: int) -> dict:
    result = collect_fixed_horizon(replicate_config(cfg, replicate), system, N)
    result.transitions.to_parquet(folder / "transitions.parquet")
    result.value_function.save(folder / "value_function.json")
    summary = {"replicate": replicate, **result.summary}
    write_json(folder / "summary.json", summary)
    print(f"[collect {system}] replicate {replicate} N={N}: {summary}", flush=True)
    return summary


def _job(cfg: Config, system: str, N: int, replicate: int) -> tuple[dict, dict[str, bytes]]:
    pin_threads()
    return in_scratch(_collect, cfg, system, N, replicate)


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="one").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    partial = Partial(records.fixed_dir(args.system), fingerprint(cfg, stage="collect_fixed_horizon"))
    # longest horizons first so the two workers finish together
    jobs = [(N, r) for N in sorted(cfg.collect.horizons, reverse=True) for r in range(cfg.collect.replicates)]
    todo = [(N, r) for N, r in jobs if not partial.done(Records.fixed_job(N, r))]
    if len(todo) < len(jobs):
        print(f"[collect {args.system}] resuming: {len(jobs) - len(todo)} (horizon, replicate) jobs kept in {partial.path}")
    with Timer(args.root, f"collect_fixed_horizon_{args.system}"):
        run_pool(_job, [(cfg, args.system, N, r) for N, r in todo], cfg.collect.workers, f"collect {args.system}",
                 cfg.workers.backend, on_done=lambda i, result: partial.finish(Records.fixed_job(*todo[i]), result[1]))
        summaries = [json.loads((partial.job(Records.fixed_job(N, r)) / "summary.json").read_text()) for N, r in jobs]
        write_provenance(partial.path, cfg)
        partial.publish()  # nothing half-written is left under the final name
        # the value functions again under models/ (in git: what the evaluations read)
        replace_dir_with_files(records.model_fixed_dir(args.system), [
            {f"{Records.fixed_job(N, r)}/value_function.json": records.fixed_value_function(args.system, N, r).read_bytes()
             for N, r in jobs}])
        table = pd.DataFrame(summaries).sort_values(["replicate", "N"])
        with atomic_file(records.collection_table(args.system)) as tmp:
            table.to_csv(tmp, index=False)
        print(table.to_string(index=False))


if __name__ == "__main__":
    cli(main)
