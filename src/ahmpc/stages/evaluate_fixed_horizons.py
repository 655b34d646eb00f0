"""Stage ``evaluate_fixed_horizons``: every fixed horizon, with and without its value function.

Reads the stored test set and ``data/fixed/<system>/N*/value_function.json`` (all checked
before anything is written); writes ``data/eval/<system>/fixed_steps.parquet`` (one row per
step), rerun recordings under ``data/recordings/<system>/fixed/`` (the folder is swapped in
whole) and ``reports/eval/<system>_fixed_episodes.csv`` (one row per episode).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ahmpc.agents import FixedHorizon
from ahmpc.config import Config
from ahmpc.evaluation.jobs import evaluate_job
from ahmpc.evaluation.records import Records
from ahmpc.stages.common import Timer, cli, in_scratch, load, parser, pin_threads, run_pool, write_evaluation
from ahmpc.stages.inputs import check_value_function, read_test_set


def _evaluate(folder: Path, cfg: Config, system: str, N: int, use_vf: bool, episodes: list, record: bool,
              inputs: Path):
    vf_path = inputs / "value_function.json"
    steps, eps = evaluate_job(cfg, system, FixedHorizon(N), str(vf_path) if vf_path.is_file() else None, use_vf,
                              episodes,
                              {"policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": -1},
                              str(folder) if record else None)
    print(f"[evaluate {system}] N={N} vf={use_vf}: mean total {eps.total.mean():.3f}", flush=True)
    return steps, eps


def _job(*args):
    """``args``: those of ``_evaluate`` and last the input files (name -> bytes)."""
    pin_threads()
    return in_scratch(_evaluate, *args[:-1], inputs=args[-1])


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="one").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    episodes = read_test_set(cfg, args.root, args.system)
    jobs = []
    for N in sorted(cfg.collect.horizons, reverse=True):
        vf_path = records.fixed_value_function(args.system, N)
        check_value_function(cfg, args.system, vf_path, f"collect_fixed_horizon@{args.system}")
        for use_vf in (True, False):
            inputs = {"value_function.json": vf_path.read_bytes()} if use_vf else {}
            jobs.append((cfg, args.system, N, use_vf, episodes, cfg.recordings.rerun, inputs))
    with Timer(args.root, f"evaluate_fixed_horizons_{args.system}"):
        results = run_pool(_job, jobs, cfg.collect.workers, f"evaluate {args.system}", cfg.workers.backend)
        eps = write_evaluation(records, args.system, "fixed", results)
        summary = eps.groupby(["policy", "vf"], sort=False)[["performance", "computation", "constraint", "total"]].mean()
        print(summary.to_string())


if __name__ == "__main__":
    cli(main)
