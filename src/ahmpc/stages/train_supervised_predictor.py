"""Stage ``train_supervised_predictor``: the supervised horizon predictor of each system.

After Gardezi and Hasan (IEEE Access 2018), as :mod:`ahmpc.agents.baselines` implements it:
``baselines.supervised.episodes`` labelling episodes are drawn from their own stream
(``seed_sequence(baselines.supervised.seed, "supervised", system)``: never one of the stored
validation, test or evaluation sets) and run closed loop with the reference horizon
``max(baselines.supervised.horizons)`` and its value function (collection replicate 0); at
every visited state every horizon of the grid is solved and the state labelled with the
smallest ``N`` whose first input is within ``tol`` of the reference's
(:func:`label_best_horizons`). A small MLP regressor is fitted to the labels
(:func:`fit_supervised_predictor`, seeded). Writes ``data/baselines/<system>/supervised.safetensors``
and ``labels.parquet``, the predictor again as ``models/<system>/supervised.safetensors`` (kept in
git: what ``evaluate_baselines`` reads) and ``reports/baselines/<system>_supervised.json`` (label
counts, fit).
The stage ``evaluate_baselines`` evaluates the saved predictor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ahmpc.config import Config
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.files import atomic_file, in_scratch, write_json
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.signals import pin_threads
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import check_value_function


def labelling_episodes(cfg: Config, system: str) -> list[dict]:
    """The labelling episodes of ``system``, from their own seed stream."""
    from ahmpc.envs import make_plant
    from ahmpc.seeding import seed_sequence

    rng = np.random.default_rng(seed_sequence(cfg.baselines.supervised.seed, "supervised", system))
    plant = make_plant(cfg, system)
    return [plant.sample_episode(rng) for _ in range(cfg.baselines.supervised.episodes)]


def _train(folder: Path, cfg: Config, system: str, inputs: Path) -> dict:
    from ahmpc.agents.baselines import fit_supervised_predictor, label_best_horizons
    from ahmpc.envs.horizon import make_horizon_env
    from ahmpc.value_function import QuadraticValueFunction

    sup = cfg.baselines.supervised
    env = make_horizon_env(cfg, system, terminal_cost=QuadraticValueFunction.load(inputs / "value_function.json"))
    labels = label_best_horizons(env, labelling_episodes(cfg, system), sup.horizons, sup.tol)
    model = fit_supervised_predictor(labels, seed=sup.seed, hidden=sup.hidden, max_iter=sup.max_iter,
                                     horizons=sup.horizons)
    model.save(folder / "supervised.safetensors")
    labels.to_parquet(folder / "labels.parquet")
    predicted = model.predict(labels[list(model.features)].to_numpy(dtype=float))
    summary = {"system": system, "states": len(labels), "episodes": sup.episodes,
               "label_counts": {str(N): int((labels.N_best == N).sum()) for N in sup.horizons},
               "train_accuracy": float(np.mean(predicted == labels.N_best.to_numpy())),
               "reference_horizon": int(sup.horizons[-1])}
    print(f"[train_supervised_predictor] {summary}", flush=True)
    return summary


def _job(cfg: Config, system: str, inputs: dict[str, bytes]):
    pin_threads()
    return in_scratch(_train, cfg, system, inputs=inputs)


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    jobs = []
    for system in args.systems:
        vf_path = records.model_fixed_value_function(system, cfg.baselines.supervised.horizons[-1], 0)
        check_value_function(cfg, system, vf_path, f"collect_fixed_horizon@{system}")
        jobs.append((cfg, system, {"value_function.json": vf_path.read_bytes()}))
    with Timer(args.root, "train_supervised_predictor"):
        results = run_pool(_job, jobs, cfg.collect.workers, "train supervised", cfg.workers.backend)
        for (_, system, _), (summary, files) in zip(jobs, results):
            out = records.baselines_dir(system)
            out.mkdir(parents=True, exist_ok=True)
            for path, data in [*((out / name, data) for name, data in files.items()),
                               (records.model_supervised(system), files["supervised.safetensors"])]:
                with atomic_file(path) as tmp:
                    tmp.write_bytes(data)
            write_json(records.supervised_summary(system), summary)


if __name__ == "__main__":
    cli(main)
