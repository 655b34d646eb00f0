"""Stage ``ablations``: the effect of two design choices of the unicycle MPC on its test set.

* ``solver``: the NLP solver (``ablations.solvers``), every horizon of ``ablations.horizons``
  without a value function, so only the solver differs: episode cost and solve time.
* ``vf_features``: the value-function input ``z`` (``ablations.vf_features``, see
  ``collision_avoidance.vf_features`` in ``params.yaml``): for each feature set and horizon a
  value function is learned from ``ablations.steps`` closed-loop steps exactly as in
  ``collect_fixed_horizon``, then the MPC is scored with it.

Writes ``reports/ablations/collision_avoidance_episodes.csv`` (one row per episode, columns
``ablation``, ``variant`` plus the usual episode record) and the value functions under
``data/ablations/collision_avoidance/<features>/N<N>/value_function.json`` (the folder is
built aside and swapped in whole once every job has finished; the test set is checked first).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pandas as pd

from ahmpc.agents import FixedHorizon
from ahmpc.collect import collect_fixed_horizon
from ahmpc.config import Config, with_solver_options
from ahmpc.evaluation.jobs import evaluate_job
from ahmpc.evaluation.records import Records
from ahmpc.stages.common import (Timer, atomic_file, cli, in_scratch, load, parser, pin_threads,
                                 replace_dir_with_files, run_pool)
from ahmpc.stages.inputs import read_test_set

SYSTEM = "collision_avoidance"


def variant_config(cfg: Config, ablation: str, variant: str) -> Config:
    """``cfg`` with one design choice of the unicycle MPC set to ``variant``."""
    if ablation == "solver":
        return with_solver_options(cfg, [SYSTEM], solver=variant)
    if ablation == "vf_features":
        return replace(cfg, collision_avoidance=replace(cfg.collision_avoidance, vf_features=variant))
    raise ValueError(f"unknown ablation {ablation!r}")


def _ablate(folder: Path, cfg: Config, ablation: str, variant: str, N: int, episodes: list) -> pd.DataFrame:
    vcfg = variant_config(cfg, ablation, variant)
    vf_path = None
    if ablation == "vf_features":
        result = collect_fixed_horizon(vcfg, SYSTEM, N, steps=cfg.ablations.steps, progress=False)
        vf_path = folder / variant / f"N{N}" / "value_function.json"
        result.value_function.save(vf_path)
    labels = {"ablation": ablation, "variant": variant, "policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": -1}
    _, eps = evaluate_job(vcfg, SYSTEM, FixedHorizon(N), str(vf_path) if vf_path else None, vf_path is not None,
                          episodes, labels, None)
    print(f"[ablations] {ablation}={variant} N={N}: mean total {eps.total.mean():.2f}, "
          f"mean solve {eps.mean_solve_time_ms.mean():.2f} ms", flush=True)
    return eps


def _job(*args) -> tuple[pd.DataFrame, dict[str, bytes]]:
    pin_threads()
    return in_scratch(_ablate, *args)


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__).parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    episodes = read_test_set(cfg, args.root, SYSTEM)
    a = cfg.ablations
    jobs = [(cfg, "vf_features", f, N, episodes) for f in a.vf_features for N in a.horizons]
    jobs += [(cfg, "solver", s, N, episodes) for s in a.solvers for N in a.horizons]
    with Timer(args.root, "ablations"):
        results = run_pool(_job, jobs, cfg.collect.workers, "ablations", cfg.workers.backend)
        eps = pd.concat([r[0] for r in results], ignore_index=True)
        with atomic_file(records.ablation_episodes(SYSTEM)) as tmp:
            eps.to_csv(tmp, index=False)
        replace_dir_with_files(records.ablation_dir(SYSTEM), [files for _, files in results])
        print(eps.groupby(["ablation", "variant", "N_fixed"], sort=False)[["total", "mean_solve_time_ms"]].mean().to_string())


if __name__ == "__main__":
    cli(main)
