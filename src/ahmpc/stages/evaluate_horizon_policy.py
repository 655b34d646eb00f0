"""Stage ``evaluate_horizon_policy``: the final SAC policy of every seed on the test set.

With and without its jointly learned value function, through the same rollout code and
record format as the fixed horizons: ``data/eval/<system>/rl_steps.parquet``,
``reports/eval/<system>_rl_episodes.csv``, recordings under ``data/recordings/<system>/rl``.
Every test set, model and value function is checked before anything is written; each
output is replaced whole.
"""

from __future__ import annotations

from pathlib import Path

from ahmpc.config import Config
from ahmpc.evaluation.records import Records
from ahmpc.stages.common import Timer, cli, in_scratch, load, parser, pin_threads, run_pool, write_evaluation
from ahmpc.stages.inputs import check_model, check_value_function, read_test_set


def _evaluate(folder: Path, cfg: Config, system: str, seed: int, use_vf: bool, episodes: list, record: bool,
              inputs: Path):

    from ahmpc.agents.sac import SACHorizon, load_sac
    from ahmpc.evaluation.jobs import evaluate_job

    policy = SACHorizon(load_sac(inputs / "model.zip", cfg.sac.backend, cfg, system), cfg.mpc.horizon_max)
    steps, eps = evaluate_job(cfg, system, policy, str(inputs / "value_function.json"), use_vf, episodes,
                              {"policy": "RL", "kind": "rl", "N_fixed": -1, "seed": seed},
                              str(folder) if record else None)
    print(f"[evaluate {system}] RL seed={seed} vf={use_vf}: mean total {eps.total.mean():.3f}, "
          f"mean N {eps.mean_N.mean():.1f}", flush=True)
    return steps, eps


def _job(*args):
    """``args``: those of ``_evaluate`` and last the input files (name -> bytes)."""
    pin_threads()
    return in_scratch(_evaluate, *args[:-1], inputs=args[-1])


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    jobs = []
    for system in args.systems:
        episodes = read_test_set(cfg, args.root, system)
        for s in cfg.sac.seeds:
            run_dir = records.rl_seed_dir(system, s)
            check_model(cfg, system, run_dir / "model.zip")
            check_value_function(cfg, system, run_dir / "value_function.json", "train_horizon_policy")
            inputs = {name: (run_dir / name).read_bytes() for name in ("model.zip", "value_function.json")}
            jobs += [(cfg, system, s, use_vf, episodes, cfg.recordings.rerun, inputs) for use_vf in (True, False)]
    with Timer(args.root, "evaluate_horizon_policy"):
        results = run_pool(_job, jobs, cfg.sac.workers, "evaluate RL", cfg.workers.backend)
        for system in args.systems:
            eps = write_evaluation(records, system, "rl", [r for job, r in zip(jobs, results) if job[1] == system])
            print(system)
            print(eps.groupby(["seed", "vf"])[["performance", "computation", "constraint", "total", "mean_N"]].mean().to_string())


if __name__ == "__main__":
    cli(main)
