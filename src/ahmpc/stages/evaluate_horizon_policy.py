"""Stage ``evaluate_horizon_policy``: the final SAC policy of every seed on every episode set.

With and without its jointly learned value function, through the same rollout code and
record format as the fixed horizons: ``data/eval/<system>/rl_steps.parquet``,
``reports/eval/<system>_rl_episodes.csv`` (columns ``set`` and ``seed``), recordings of the
test-set episodes under ``data/recordings/<system>/rl``. The actors and value functions are read
from ``models/<system>/rl/seed<s>/`` (what ``train_horizon_policy`` keeps in git). Every episode
set, model and value function is checked before anything is written; each output is replaced whole. A job is
(set, system, seed, vf); finished jobs are kept in ``data/eval/<system>/rl_jobs.partial/`` and
not rerun after an interruption (same config, inputs and code).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from ahmpc.config import Config
from ahmpc.rollout.records import rl_labels
from ahmpc.runtime.cli import cli, start
from ahmpc.runtime.pool import scratch_job
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import run_evaluation
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import check_models, check_value_function, read_episode_sets


def _evaluate(folder: Path, cfg: Config, system: str, seed: int, use_vf: bool, episode_set: str, episodes: list,
              record: bool, inputs: Path):

    from ahmpc.agents.sac import SACHorizon, load_sac
    from ahmpc.rollout.jobs import evaluate_job

    policy = SACHorizon(load_sac(inputs / "actor.safetensors", cfg.sac.backend, cfg, system), cfg.mpc.horizon_max)
    return evaluate_job(cfg, system, policy, str(inputs / "value_function.json"), use_vf, episodes,
                        rl_labels(seed, episode_set), str(folder) if record else None,
                        progress=f"{system} {episode_set} RL seed={seed}")


_job = partial(scratch_job, _evaluate)  # one pool job: _evaluate in scratch folders


def evaluation_jobs(cfg: Config, records, system: str, sets: dict[str, list]) -> tuple[list, list[Path]]:
    """The ``(name, job)`` pairs of ``system`` on the episode sets ``sets`` (name -> episodes), in
    the order the stage runs them, and the actor and value-function files they read (checked
    first: a bad model fails before any job runs)."""
    check_models(cfg, [(system, records.model_rl_actor(system, s)) for s in cfg.sac.seeds])
    files, inputs = {}, []
    for s in cfg.sac.seeds:
        actor, vf = records.model_rl_actor(system, s), records.model_rl_value_function(system, s)
        check_value_function(cfg, system, vf, "train_horizon_policy")
        files[s] = {"actor.safetensors": actor.read_bytes(), "value_function.json": vf.read_bytes()}
        inputs += [actor, vf]
    jobs = [(f"{name}/seed{s}/{'vf' if use_vf else 'novf'}",
             (cfg, system, s, use_vf, name, episodes, cfg.recordings.rerun and name == "test", files[s]))
            for name, episodes in sets.items() for s in cfg.sac.seeds for use_vf in (True, False)]
    return jobs, inputs


def main(argv: list[str] | None = None) -> None:
    args, cfg, records = start(__doc__, "many", argv)
    groups, inputs = {}, []
    for system in args.systems:  # every input checked before any job runs
        sets, set_files = read_episode_sets(cfg, args.root, system)
        groups[system], model_files = evaluation_jobs(cfg, records, system, sets)
        inputs += set_files + model_files
    with Timer(args.root, "evaluate_horizon_policy"):
        tables = run_evaluation(records, "rl", groups, _job, cfg.sac.workers, "evaluate RL", cfg.workers.backend,
                                fingerprint(cfg, inputs, "evaluate_horizon_policy"))
        for system, eps in tables.items():
            print(system)
            print(eps.groupby(["set", "seed", "vf"])[["performance", "computation", "constraint", "total",
                                                      "mean_N"]].mean().to_string())


if __name__ == "__main__":
    cli(main)
