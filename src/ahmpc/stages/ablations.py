"""Stage ``ablations``: the effect of two design choices of the unicycle MPC on its test set.

* ``solver``: the NLP solver (``ablations.solvers``), every horizon of ``ablations.horizons``
  without a value function, so only the solver differs: episode cost and solve time.
* ``vf_features``: the value-function input ``z`` (``ablations.vf_features``, see
  ``collision_avoidance.vf_features`` in ``params.yaml``): for each feature set and horizon a
  value function is learned from ``ablations.steps`` closed-loop steps exactly as in
  ``collect_fixed_horizon``, then the MPC is scored with it.

Writes ``reports/ablations/collision_avoidance_episodes.csv`` (one row per episode, columns
``ablation``, ``variant`` plus the usual episode record) and the value functions under
``data/ablations/collision_avoidance/<features>/N<N>/value_function.json``.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pandas as pd

from ahmpc.agents import FixedHorizon
from ahmpc.collect import collect_fixed_horizon
from ahmpc.config import Config, with_solver_options
from ahmpc.evaluation.jobs import evaluate_job
from ahmpc.evaluation.test_set import load_test_set, test_set_path
from ahmpc.stages.common import Timer, load, parser, pin_threads, run_pool

SYSTEM = "collision_avoidance"


def variant_config(cfg: Config, ablation: str, variant: str) -> Config:
    """``cfg`` with one design choice of the unicycle MPC set to ``variant``."""
    if ablation == "solver":
        return with_solver_options(cfg, [SYSTEM], solver=variant)
    if ablation == "vf_features":
        return replace(cfg, collision_avoidance=replace(cfg.collision_avoidance, vf_features=variant))
    raise ValueError(f"unknown ablation {ablation!r}")


def _job(cfg: Config, ablation: str, variant: str, N: int, episodes: list, vf_dir: str) -> pd.DataFrame:
    pin_threads()
    vcfg = variant_config(cfg, ablation, variant)
    vf_path = None
    if ablation == "vf_features":
        result = collect_fixed_horizon(vcfg, SYSTEM, N, steps=cfg.ablations.steps, progress=False)
        vf_path = Path(vf_dir) / variant / f"N{N}" / "value_function.json"
        vf_path.parent.mkdir(parents=True, exist_ok=True)
        result.value_function.save(vf_path)
    labels = {"ablation": ablation, "variant": variant, "policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": -1}
    _, eps = evaluate_job(vcfg, SYSTEM, FixedHorizon(N), str(vf_path) if vf_path else None, vf_path is not None,
                          episodes, labels, None)
    print(f"[ablations] {ablation}={variant} N={N}: mean total {eps.total.mean():.2f}, "
          f"mean solve {eps.mean_solve_time_ms.mean():.2f} ms", flush=True)
    return eps


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__).parse_args(argv)
    cfg = load(args)
    root = Path(args.root)
    episodes = load_test_set(test_set_path(root, SYSTEM), SYSTEM)
    vf_dir = root / "data" / "ablations" / SYSTEM
    a = cfg.ablations
    jobs = [(cfg, "vf_features", f, N, episodes, str(vf_dir)) for f in a.vf_features for N in a.horizons]
    jobs += [(cfg, "solver", s, N, episodes, str(vf_dir)) for s in a.solvers for N in a.horizons]
    shutil.rmtree(vf_dir, ignore_errors=True)
    with Timer(root, "ablations"):
        eps = pd.concat(run_pool(_job, jobs, cfg.collect.workers, "ablations"), ignore_index=True)
        out = root / "reports" / "ablations" / f"{SYSTEM}_episodes.csv"
        out.parent.mkdir(parents=True, exist_ok=True)
        eps.to_csv(out, index=False)
        print(eps.groupby(["ablation", "variant", "N_fixed"], sort=False)[["total", "mean_solve_time_ms"]].mean().to_string())


if __name__ == "__main__":
    main()
