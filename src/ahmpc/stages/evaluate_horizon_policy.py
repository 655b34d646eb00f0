"""Stage ``evaluate_horizon_policy``: the final SAC policy of every seed on the test set.

With and without its jointly learned value function, through the same rollout code and
record format as the fixed horizons: ``data/eval/<system>/rl_steps.parquet``,
``reports/eval/<system>_rl_episodes.csv``, recordings under ``data/recordings/<system>/rl``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

from ahmpc.config import Config
from ahmpc.evaluation.test_set import load_test_set, test_set_path
from ahmpc.stages.common import Timer, load, parser, pin_threads, run_pool


def _job(cfg: Config, system: str, seed: int, use_vf: bool, run_dir: str, episodes: list, record_dir: str | None):
    pin_threads()
    import torch

    from ahmpc.agents.sac import SACHorizon, load_sac
    from ahmpc.evaluation.jobs import evaluate_job

    torch.set_num_threads(1)
    model_path = Path(run_dir) / "model.zip"
    if not model_path.is_file():
        raise FileNotFoundError(f"missing {model_path}; run `dvc repro train_horizon_policy`")
    policy = SACHorizon(load_sac(model_path, cfg.sac.backend, cfg, system), cfg.mpc.horizon_max)
    steps, eps = evaluate_job(cfg, system, policy, str(Path(run_dir) / "value_function.json"), use_vf, episodes,
                              {"policy": "RL", "kind": "rl", "N_fixed": -1, "seed": seed}, record_dir)
    print(f"[evaluate {system}] RL seed={seed} vf={use_vf}: mean total {eps.total.mean():.3f}, "
          f"mean N {eps.mean_N.mean():.1f}", flush=True)
    return steps, eps


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    root = Path(args.root)
    jobs = []
    for system in args.systems:
        episodes = load_test_set(test_set_path(root, system), system)
        rec = root / "data" / "recordings" / system / "rl"
        shutil.rmtree(rec, ignore_errors=True)
        jobs += [(cfg, system, s, use_vf, str(root / "data" / "rl" / system / f"seed{s}"), episodes,
                  str(rec) if cfg.evaluation.record_rerun else None)
                 for s in cfg.sac.seeds for use_vf in (True, False)]
    with Timer(root, "evaluate_horizon_policy"):
        results = run_pool(_job, jobs, cfg.sac.workers, "evaluate RL")
        for system in args.systems:
            mine = [r for job, r in zip(jobs, results) if job[1] == system]
            steps = pd.concat([r[0] for r in mine], ignore_index=True)
            eps = pd.concat([r[1] for r in mine], ignore_index=True)
            out = root / "data" / "eval" / system
            out.mkdir(parents=True, exist_ok=True)
            steps.to_parquet(out / "rl_steps.parquet")
            (root / "reports" / "eval").mkdir(parents=True, exist_ok=True)
            eps.to_csv(root / "reports" / "eval" / f"{system}_rl_episodes.csv", index=False)
            print(system)
            print(eps.groupby(["seed", "vf"])[["performance", "computation", "constraint", "total", "mean_N"]].mean().to_string())


if __name__ == "__main__":
    main()
