"""Evidence for the multi-start MPC default: ``python -m ahmpc.tools.multistart``.

Fixed-horizon closed loops of the unicycle (``collision_avoidance``) without value function,
on CasADi's VM (``jit: false``, nothing compiled), once per multi-start variant
(:data:`VARIANTS`: ``SolverConfig.starts`` / ``starts_mode``), on two episode sets:

* ``known``: the stall of issue 11, stored test episode ``--test-episode`` (default 4) of
  ``data/test_sets/collision_avoidance.json``; used only to show that the stall is fixed;
* ``validation``: ``--episodes`` fresh episodes drawn from ``seed_sequence(--seed,
  "multistart-validation", system)`` (default seed 999, not the test seed); the default of
  ``starts`` and ``starts_mode`` is chosen on these.

Printed (and written as JSON with ``--out``): per set, variant and ``N`` the summed episode
totals, goals reached, violations, mean solve time in ms (``SolveRecord.solve_time_s``,
which counts every start) and the mean number of starts solved per step. Timings depend on
the machine's load: compare variants of the same run only. The results are in
``docs/multistart_notes.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahmpc.agents import FixedHorizon
from ahmpc.config import Config, load_config, with_solver_options
from ahmpc.envs import make_horizon_env, make_plant
from ahmpc.evaluation.records import Records, episode_summary
from ahmpc.evaluation.rollout import step_row
from ahmpc.evaluation.runner import closed_loop
from ahmpc.evaluation.test_set import load_test_set
from ahmpc.seeding import seed_sequence

SYSTEM = "collision_avoidance"
# name -> SolverConfig changes; "single" is the warm start alone (starts: 1)
VARIANTS: dict[str, dict[str, Any]] = {
    "single": {"starts": 1},
    "stall-3": {"starts": 3, "starts_mode": "stall"},
    "stall-4": {"starts": 4, "starts_mode": "stall"},
    "always-3": {"starts": 3, "starts_mode": "always"},
    "always-4": {"starts": 4, "starts_mode": "always"},
}


def validation_episodes(cfg: Config, n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` unicycle episodes from the stream ``multistart-validation`` of ``seed`` (disjoint
    from the test, collection and training streams, :mod:`ahmpc.seeding`)."""
    rng = np.random.default_rng(seed_sequence(seed, "multistart-validation", SYSTEM))
    plant = make_plant(cfg, SYSTEM)
    return [plant.sample_episode(rng) for _ in range(n)]


def run(cfg: Config, episodes: list[dict[str, Any]], horizons: list[int], variants: list[str]) -> pd.DataFrame:
    """One row per (variant, N, episode): the episode summary plus ``starts_per_step``."""
    rows = []
    for name in variants:
        vcfg = with_solver_options(cfg, [SYSTEM], jit=False, **VARIANTS[name])
        env = make_horizon_env(vcfg, SYSTEM)
        for N in horizons:
            for i, episode in enumerate(episodes):
                steps = list(closed_loop(env, FixedHorizon(N), episodes=[episode], terminal_cost=None))
                summary = episode_summary(pd.DataFrame([step_row(s) for s in steps]))
                starts = np.mean([s.record.starts_tried for s in steps])
                rows.append({"variant": name, "N": N, "episode": i, **summary, "starts_per_step": float(starts)})
    return pd.DataFrame(rows)


def table(eps: pd.DataFrame) -> pd.DataFrame:
    """Per (variant, N): summed totals, goals, violations, mean solve ms and starts per step."""
    return eps.groupby(["variant", "N"], sort=False).agg(
        total=("total", "sum"), goals=("goal_reached", "sum"), violations=("violation", "sum"),
        solve_ms=("mean_solve_time_ms", "mean"), starts_per_step=("starts_per_step", "mean"),
        episodes=("episode", "count")).reset_index()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--project", type=Path, default=Path("."), help="project root (params.yaml, data/test_sets)")
    ap.add_argument("--sets", nargs="+", choices=("known", "validation"), default=["known", "validation"])
    ap.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--known-horizons", nargs="+", type=int, default=[10, 15, 20, 30, 40])
    ap.add_argument("--validation-horizons", nargs="+", type=int, default=[10, 20, 30])
    ap.add_argument("--test-episode", type=int, default=4)
    ap.add_argument("--episodes", type=int, default=10, help="validation episodes")
    ap.add_argument("--seed", type=int, default=999, help="root seed of the validation episodes")
    ap.add_argument("--out", type=Path, help="JSON file for the tables and the per-episode rows (replaced)")
    args = ap.parse_args(argv)
    cfg = load_config(args.project / "params.yaml")
    if args.seed == cfg.test.seed:
        ap.error(f"--seed {args.seed} is test.seed of params.yaml: validation episodes must not be test episodes")
    out: dict[str, Any] = {"load_before": os.getloadavg(), "variants": {v: VARIANTS[v] for v in args.variants}}
    for name in args.sets:
        if name == "known":
            test_set = load_test_set(Records(args.project).test_set(SYSTEM), SYSTEM)
            if not 0 <= args.test_episode < len(test_set):
                ap.error(f"--test-episode {args.test_episode} not in the stored test set (0..{len(test_set) - 1})")
            episodes, horizons = [test_set[args.test_episode]], args.known_horizons
        else:
            episodes, horizons = validation_episodes(cfg, args.episodes, args.seed), args.validation_horizons
        t0 = time.perf_counter()
        eps = run(cfg, episodes, horizons, args.variants)
        summary = table(eps)
        print(f"\n## {name} ({len(episodes)} episodes, {time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f})")
        print(summary.to_string(index=False, float_format=lambda v: f"{v:.2f}"), flush=True)
        out[name] = {"table": summary.to_dict("records"), "episodes": eps.to_dict("records")}
    out["load_after"] = os.getloadavg()
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
