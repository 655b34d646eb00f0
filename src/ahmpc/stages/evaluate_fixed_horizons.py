"""Stage ``evaluate_fixed_horizons``: every fixed horizon, with and without its value function.

Reads the stored test set and ``data/fixed/<system>/N*/value_function.json``; writes
``data/eval/<system>/fixed_steps.parquet`` (one row per step), rerun recordings under
``data/recordings/<system>/fixed/`` and ``reports/eval/<system>_fixed_episodes.csv``
(one row per episode).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

from ahmpc.agents import FixedHorizon
from ahmpc.config import Config
from ahmpc.evaluation.jobs import evaluate_job
from ahmpc.evaluation.test_set import load_test_set, test_set_path
from ahmpc.stages.common import Timer, load, parser, pin_threads, run_pool


def _job(cfg: Config, system: str, N: int, use_vf: bool, vf_path: str, episodes: list, record_dir: str | None):
    pin_threads()
    steps, eps = evaluate_job(cfg, system, FixedHorizon(N), vf_path, use_vf, episodes,
                              {"policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": -1}, record_dir)
    print(f"[evaluate {system}] N={N} vf={use_vf}: mean total {eps.total.mean():.3f}", flush=True)
    return steps, eps


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="one").parse_args(argv)
    cfg = load(args)
    root = Path(args.root)
    episodes = load_test_set(test_set_path(root, args.system), args.system)
    rec = root / "data" / "recordings" / args.system / "fixed"
    jobs = []
    for N in sorted(cfg.collect.horizons, reverse=True):
        vf_path = root / "data" / "fixed" / args.system / f"N{N}" / "value_function.json"
        if not vf_path.is_file():
            raise FileNotFoundError(f"missing value function {vf_path}; run `dvc repro collect_fixed_horizon`")
        for use_vf in (True, False):
            jobs.append((cfg, args.system, N, use_vf, str(vf_path), episodes,
                         str(rec) if cfg.evaluation.record_rerun else None))
    shutil.rmtree(rec, ignore_errors=True)  # only once every input is known to exist
    with Timer(root, f"evaluate_fixed_horizons_{args.system}"):
        results = run_pool(_job, jobs, cfg.collect.workers, f"evaluate {args.system}")
        steps = pd.concat([r[0] for r in results], ignore_index=True)
        eps = pd.concat([r[1] for r in results], ignore_index=True)
        out = root / "data" / "eval" / args.system
        out.mkdir(parents=True, exist_ok=True)
        steps.to_parquet(out / "fixed_steps.parquet")
        (root / "reports" / "eval").mkdir(parents=True, exist_ok=True)
        eps.to_csv(root / "reports" / "eval" / f"{args.system}_fixed_episodes.csv", index=False)
        summary = eps.groupby(["policy", "vf"], sort=False)[["performance", "computation", "constraint", "total"]].mean()
        print(summary.to_string())


if __name__ == "__main__":
    main()
