"""Stage ``evaluate_horizon_policy``: the kept SAC policy of every seed on every episode set.

The checkpoint ``learner.checkpoint`` kept (policy ``RL``), with and without its value function,
on every set, and the seed's step-0 checkpoint (policy ``RL step 0``, the untrained actor with
the value function of that moment) on the evaluation set, through the same rollout code and
record format as the fixed horizons: ``reports/eval/<system>_rl_steps.parquet`` (one row per step of the sets the analysis reads, :func:`ahmpc.rollout.records.step_sets`; every set's in ``data/``),
``reports/eval/<system>_rl_episodes.csv`` (columns ``set`` and ``seed``), recordings of the
test-set episodes under ``data/recordings/<system>/rl``. The actors, value functions and
``learner.json`` (``N*``) are read from ``models/<system>/rl/seed<s>/`` (what
``train_horizon_policy`` keeps in git); each acts with the observation and action of
``learner`` (with ``learner.recipe: screened``, overridden by the recipe it was trained with). Every episode set, model and value function is checked before anything is
written; each output is replaced whole. A job is (set, system, seed, checkpoint, vf); finished
jobs are kept in ``data/eval/<system>/rl_jobs.partial/`` and not rerun after an interruption
(same config, inputs and code).
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

from ahmpc.config import Config
from ahmpc.stages.recipe import learner_config
from ahmpc.rollout.records import rl_labels, rl_step0_labels
from ahmpc.runtime.cli import InputError, cli, start
from ahmpc.runtime.pool import scratch_job
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import run_evaluation
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import check_value_function, read_episode_sets


def check_models(cfg: Config, models: list[tuple[str, Path]]) -> None:
    """Every ``(system, path)`` is a saved policy of ``cfg.learner``'s algorithm (SAC: of ``cfg.sac.backend``) whose observations are
    ``system``'s horizon-env observations (:func:`ahmpc.agents.learned.load_policy` checks both); the
    first bad model raises. Loading an sbx model here starts JAX in the stage process, which is
    harmless: :func:`ahmpc.runtime.pool.run_pool` spawns its workers, it does not fork them.
    """
    from ahmpc.agents.learned import load_policy
    from ahmpc.agents.sac import ModelFileError

    for system, path in models:
        try:
            load_policy(Path(path), cfg, system)
        except ModelFileError as exc:
            raise InputError(f"{exc}; run `dvc repro train_horizon_policy`") from None


def _evaluate(folder: Path, cfg: Config, system: str, seed: int, checkpoint: str, use_vf: bool, episode_set: str,
              episodes: list, record: bool, inputs: Path):
    import numpy as np

    from ahmpc.agents.learned import load_policy
    from ahmpc.agents.sac import SACHorizon
    from ahmpc.rollout.jobs import evaluate_job

    actor = load_policy(inputs / "actor.safetensors", cfg, system)
    norm = inputs / "normalization.json"
    normalizer = None
    if norm.is_file():
        n = json.loads(norm.read_text())
        normalizer = (np.asarray(n["mean"]), np.asarray(n["var"]), float(n["clip"]))
    N_star = json.loads((inputs / "learner.json").read_text())["N_star"]
    labels = rl_labels(seed, episode_set) if checkpoint == "chosen" else rl_step0_labels(seed, episode_set)
    return evaluate_job(cfg, system, lambda env: SACHorizon(actor, cfg.mpc.horizon_max, env=env, normalizer=normalizer),
                        str(inputs / "value_function.json"), use_vf, episodes, labels,
                        str(folder) if record else None, progress=f"{system} {episode_set} {labels['policy']} seed={seed}",
                        learner=cfg.learner, N_star=N_star)


_job = partial(scratch_job, _evaluate)  # one pool job: _evaluate in scratch folders


def evaluation_jobs(cfg: Config, records, system: str, sets: dict[str, list]) -> tuple[list, list[Path]]:
    """The ``(name, job)`` pairs of ``system`` on the episode sets ``sets`` (name -> episodes), in
    the order the stage runs them, and the actor and value-function files they read (checked
    first: a bad model fails before any job runs). Each policy is rebuilt with the learner options
    it was trained with (:func:`ahmpc.stages.recipe.learner_config`: with ``learner.recipe: screened``
    the recipe file, listed among the files read)."""
    cfg, recipe = learner_config(cfg, records.root, system)
    checkpoints = {"chosen": None, "step0": "evaluation"}  # checkpoint -> the one set it is scored on (None: all)
    check_models(cfg, [(system, records.model_rl_checkpoint(system, s, c) / "actor.safetensors")
                       for c in checkpoints for s in cfg.sac.seeds])
    files, inputs = {}, list(recipe)
    for s in cfg.sac.seeds:
        learner = records.model_rl_learner(system, s)
        if not learner.is_file():
            raise InputError(f"{learner} not found; run `dvc repro train_horizon_policy`")
        for c in checkpoints:
            folder = records.model_rl_checkpoint(system, s, c)
            check_value_function(cfg, system, folder / "value_function.json", "train_horizon_policy")
            paths = [folder / n for n in ("actor.safetensors", "value_function.json", "normalization.json")
                     if (folder / n).is_file()] + [learner]
            files[s, c] = {p.name: p.read_bytes() for p in paths}
            inputs += paths
    jobs = [(f"{name}/seed{s}/{c}/{'vf' if use_vf else 'novf'}".replace("/chosen/", "/"),
             (cfg, system, s, c, use_vf, name, episodes, cfg.recordings.rerun and name == "test" and c == "chosen",
              files[s, c]))
            for c, only in checkpoints.items() for name, episodes in sets.items() if only in (None, name)
            for s in cfg.sac.seeds for use_vf in ((True, False) if c == "chosen" else (True,))]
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
            print(eps.groupby(["set", "policy", "seed", "vf"])[["performance", "computation", "constraint", "total",
                                                      "mean_N"]].mean().to_string())


if __name__ == "__main__":
    cli(main)
