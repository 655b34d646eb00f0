"""Stage ``train_supervised_predictor``: the supervised horizon predictors of each system.

After Gardezi and Hasan (IEEE Access 2018), as :mod:`ahmpc.agents.baselines` implements it, one
predictor per value-function replicate ``r`` (``collect.replicates``), so that the baseline's
learned part is replicated like every other result: ``baselines.supervised.episodes`` labelling
episodes are drawn from their own stream (``seed_sequence(baselines.supervised.seed,
"supervised", system, r)``: never one of the stored validation, test or evaluation sets) and
run closed loop with the reference horizon ``max(baselines.supervised.horizons)`` and its
value function of replicate ``r``; at every visited state every horizon of the grid is solved
and the state labelled with the smallest ``N`` whose first input is within ``tol`` of the
reference's (:func:`label_best_horizons`). A small MLP regressor is fitted to the labels
(:func:`fit_supervised_predictor`, its seed from ``seed_sequence(baselines.supervised.seed,
"supervised fit", system, r)``). Writes the replicates' predictors in one file
(:func:`save_predictors`) as ``models/<system>/supervised.safetensors`` (kept in git: what
``evaluate_baselines`` reads),
their labels (column ``replicate``) as ``data/baselines/<system>/labels.parquet`` and
``reports/baselines/<system>_supervised.json`` (label counts and fit, by replicate).
The stage ``evaluate_baselines`` runs predictor ``r`` with value function ``r``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ahmpc.config import Config
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.files import atomic_file, in_scratch, write_json
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.signals import pin_threads
from ahmpc.runtime.timing import Timer
from ahmpc.seeding import seed_sequence
from ahmpc.stages.inputs import check_value_function


def labelling_episodes(cfg: Config, system: str, replicate: int) -> list[dict]:
    """The labelling episodes of ``system``'s replicate ``replicate``, from their own seed stream."""
    from ahmpc.envs import make_plant

    rng = np.random.default_rng(seed_sequence(cfg.baselines.supervised.seed, "supervised", system, replicate))
    plant = make_plant(cfg, system)
    return [plant.sample_episode(rng) for _ in range(cfg.baselines.supervised.episodes)]


def fit_seed(cfg: Config, system: str, replicate: int) -> int:
    """The regressor's seed of ``system``'s replicate ``replicate``."""
    ss = seed_sequence(cfg.baselines.supervised.seed, "supervised fit", system, replicate)
    return int(ss.generate_state(1)[0])


def _train(folder: Path, cfg: Config, system: str, replicate: int, inputs: Path) -> tuple[dict, object, pd.DataFrame]:
    from ahmpc.agents.baselines import fit_supervised_predictor, label_best_horizons
    from ahmpc.envs.horizon import make_horizon_env
    from ahmpc.mpc import shared_mpc
    from ahmpc.value_function import QuadraticValueFunction

    sup = cfg.baselines.supervised
    vf = QuadraticValueFunction.load(inputs / "value_function.json")
    env = make_horizon_env(cfg, system, shared_mpc(cfg, system), terminal_cost=vf)
    labels = label_best_horizons(env, labelling_episodes(cfg, system, replicate), sup.horizons, sup.tol)
    model = fit_supervised_predictor(labels, seed=fit_seed(cfg, system, replicate), hidden=sup.hidden,
                                     max_iter=sup.max_iter, horizons=sup.horizons)
    predicted = model.predict(labels[list(model.features)].to_numpy(dtype=float))
    summary = {"replicate": replicate, "states": len(labels),
               "label_counts": {str(N): int((labels.N_best == N).sum()) for N in sup.horizons},
               "train_accuracy": float(np.mean(predicted == labels.N_best.to_numpy()))}
    print(f"[train_supervised_predictor] {system} {summary}", flush=True)
    return summary, model, labels.assign(replicate=replicate)


def _job(cfg: Config, system: str, replicate: int, inputs: dict[str, bytes]):
    pin_threads()
    return in_scratch(_train, cfg, system, replicate, inputs=inputs)[0]


def main(argv: list[str] | None = None) -> None:
    from ahmpc.agents.baselines import save_predictors

    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    sup = cfg.baselines.supervised
    jobs = []
    for system in args.systems:
        for r in range(cfg.collect.replicates):
            vf_path = records.model_fixed_value_function(system, sup.horizons[-1], r)
            check_value_function(cfg, system, vf_path, f"collect_fixed_horizon@{system}")
            jobs.append((cfg, system, r, {"value_function.json": vf_path.read_bytes()}))
    jobs.sort(key=lambda job: job[1] != "collision_avoidance")  # collision avoidance first: its labelling takes longest
    with Timer(args.root, "train_supervised_predictor"):
        results = run_pool(_job, jobs, cfg.collect.workers, "train supervised", cfg.workers.backend)
        for system in args.systems:
            mine = [result for (_, s, _, _), result in zip(jobs, results) if s == system]  # replicates in order
            with atomic_file(records.supervised_labels(system)) as tmp:
                pd.concat([labels for _, _, labels in mine], ignore_index=True).to_parquet(tmp)
            save_predictors(records.model_supervised(system), [model for _, model, _ in mine])  # atomic
            write_json(records.supervised_summary(system), {
                "system": system, "episodes": sup.episodes, "reference_horizon": int(sup.horizons[-1]),
                "replicates": [summary for summary, _, _ in mine]})


if __name__ == "__main__":
    cli(main)
