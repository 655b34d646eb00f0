"""Stage ``train_horizon_policy``: SAC horizon policies with joint value functions, every seed.

Writes ``data/rl/<system>/seed<s>/{model.zip, value_function.json, curve.csv, provenance.json}``
and ``reports/rl/<system>_curve.csv`` (test-set cost every ``sac.eval_every`` steps,
all seeds). All (system, seed) runs share one pool of ``sac.workers`` processes, one
thread each, longest runs first: dvc runs stages one at a time, so a per-system stage
would leave a core idle while its third seed trains.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

from ahmpc.config import Config
from ahmpc.evaluation.test_set import load_test_set, test_set_path
from ahmpc.stages.common import Timer, load, parser, pin_threads, run_pool, write_json, write_provenance


def _job(cfg: Config, system: str, seed: int, episodes: list, out: str) -> dict:
    pin_threads()
    from ahmpc.train import train_horizon_policy  # torch is imported in the worker only

    d = Path(out) / f"seed{seed}"
    summary = train_horizon_policy(cfg, system, seed, episodes, d)
    write_provenance(d, cfg, {"summary": summary})
    print(f"[train {system}] seed {seed}: {summary}", flush=True)
    return summary


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    root = Path(args.root)
    jobs = []
    for system in args.systems:  # collision avoidance first: its runs take longest
        episodes = load_test_set(test_set_path(root, system), system)
        tmp = root / "data" / "rl" / f"{system}.partial"
        shutil.rmtree(tmp, ignore_errors=True)
        jobs += [(cfg, system, s, episodes, str(tmp)) for s in cfg.sac.seeds]
    jobs.sort(key=lambda job: job[1] != "collision_avoidance")
    with Timer(root, "train_horizon_policy"):
        summaries = run_pool(_job, jobs, cfg.sac.workers, "train")
        for system in args.systems:
            out = root / "data" / "rl" / system
            shutil.rmtree(out, ignore_errors=True)
            (root / "data" / "rl" / f"{system}.partial").rename(out)  # nothing half-written left behind
            curves = pd.concat([pd.read_csv(out / f"seed{s}" / "curve.csv") for s in cfg.sac.seeds], ignore_index=True)
            (root / "reports" / "rl").mkdir(parents=True, exist_ok=True)
            curves.to_csv(root / "reports" / "rl" / f"{system}_curve.csv", index=False)
            write_json(root / "reports" / "rl" / f"{system}_training.json",
                       [s for s in summaries if s["system"] == system])


if __name__ == "__main__":
    main()
