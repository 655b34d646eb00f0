"""The protocol's numbers that the finished stages of a study allow, computed with the report's
own functions (``ahmpc.evaluation.metrics`` / ``intervals`` / ``statistics``), for a study whose
baselines, ablations and report did not run.

    PYTHONPATH=src python docs/evidence/study9_partial/partial_protocol.py docs/evidence/study9_partial

reads ``<dir>/<system>_fixed_episodes.csv`` (stage evaluate_fixed_horizons) and, where present,
``<dir>/<system>_rl_episodes.csv`` (evaluate_horizon_policy), ``<dir>/<system>_baselines_episodes.csv``
(evaluate_baselines), ``<dir>/<system>_curve.csv``
(train_horizon_policy); prints a Markdown summary. Sets as in the report: the best fixed horizon
on validation, everything else on the evaluation set, the test-set criteria of issue 11 on test.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import pandas as pd

from ahmpc.config import SYSTEMS, load_config
from ahmpc.evaluation import intervals as st
from ahmpc.evaluation.metrics import score_matrices_of, validation_fixed
from ahmpc.evaluation.records import BASELINES, ITERATIVE_DEEPENING, SUPERVISED, Records, load_episodes
from ahmpc.evaluation.statistics import (convergence_step, curve_jumps, per_replicate, policy_stats,
                                         vf_improvement, vf_lowers_fixed)


def _ci(c) -> str:
    d = c.as_dict()
    return (f"{d['mean_gain']:+.2f} [{d['ci95'][0]:.2f}, {d['ci95'][1]:.2f}] {d['verdict']}; whole runs "
            f"[{d['ci95_whole_runs'][0]:.2f}, {d['ci95_whole_runs'][1]:.2f}] {d['verdict_whole_runs']}")


def main(folder: Path) -> None:
    cfg = load_config("params.yaml").statistics
    boot = {"seed": cfg.seed, "reps": cfg.reps, "confidence": cfg.confidence}
    with tempfile.TemporaryDirectory() as tmp:
        rec = Records(tmp)
        for system in SYSTEMS:
            kinds = []
            for kind in ("fixed", "rl", BASELINES):
                src = folder / f"{system}_{kind}_episodes.csv"
                if src.is_file():
                    rec.episodes(system, kind).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy(src, rec.episodes(system, kind))
                    kinds.append(kind)
            if not kinds:
                continue
            print(f"\n## {system}\n")
            val = validation_fixed(Path(tmp), system)  # what the report's choice reads
            best_N = st.best_fixed_horizon(val, run="replicate")
            means = st.fixed_horizon_means(val, run="replicate").sort_values()
            print(f"- best fixed horizon on **validation**: N = {best_N}; validation means "
                  + ", ".join(f"N = {int(N)} {v:.2f}" for N, v in means.head(4).items()))
            test = load_episodes(tmp, system, kinds=tuple(k for k in kinds if k != BASELINES), episode_set="test")
            ps = policy_stats(test)
            lowers, compared = vf_lowers_fixed(vf_improvement(ps))
            print(f"- **test**: the value function lowers the paired mean at N = {lowers} ({len(lowers)} of {compared})")
            fx = test[(test.kind == "fixed") & test.vf]
            if system == "collision_avoidance":  # the cart-pendulum has no goal
                goals = per_replicate(fx, "goal_reached").get("N=5")
                print(f"- **test**: N = 5 with VF, goals by replicate: {goals}")
                nv = test[(test.kind == "fixed") & ~test.vf & (test.N_fixed >= 10)]
                print(f"- **test**: no VF, N >= 10, episodes without goal: {int((~nv.goal_reached.astype(bool)).sum())}")
            curve_path = folder / f"{system}_curve.csv"
            if curve_path.is_file():
                curve = pd.read_csv(curve_path)
                final = curve[curve.step == curve.step.max()].set_index("seed").total
                print(f"- training curve (test set, seeds {sorted(curve.seed.unique().tolist())}): convergence step "
                      f"{convergence_step(curve)}; late jumps {curve_jumps(curve)}; final test total by seed "
                      + ", ".join(f"{int(k)} {v:.2f}" for k, v in final.items()))
            if "rl" not in kinds:
                continue
            ev = load_episodes(tmp, system, kinds=tuple(kinds), episode_set="evaluation")
            scores = score_matrices_of(ev)
            # means only: the report's per-policy intervals share one bootstrap stream over all
            # policies (interval_estimates), so a subset would not reproduce them; the paired
            # comparisons below are seeded per call, as in the report
            for key in ("RL/vf", "RL/novf", f"N={best_N}/vf", "oracle/vf", f"{ITERATIVE_DEEPENING}/vf", f"{SUPERVISED}/vf"):
                if key in scores:
                    print(f"- **evaluation** {key}: mean {scores[key].mean():.2f}")
            print(f"- **evaluation** RL against N = {best_N} (paired gain): {_ci(st.paired_comparison(scores['RL/vf'], scores[f'N={best_N}/vf'], **boot))}")
            print(f"- **evaluation** oracle against N = {best_N}: {_ci(st.paired_comparison(scores['oracle/vf'], scores[f'N={best_N}/vf'], **boot))}")
            for name in (ITERATIVE_DEEPENING, SUPERVISED):
                if f"{name}/vf" in scores:
                    print(f"- **evaluation** {name} against N = {best_N}: {_ci(st.paired_comparison(scores[f'{name}/vf'], scores[f'N={best_N}/vf'], **boot))}")
            print(f"- **evaluation** RL with against without its value function: {_ci(st.paired_comparison(scores['RL/vf'], scores['RL/novf'], **boot))}")
            rl = ev[ev.kind == "rl"]
            print(f"- **evaluation** RL with its value function, per seed: "
                  + ", ".join(f"{int(k)} {v:.2f}" for k, v in rl[rl.vf].groupby("seed").total.mean().items()))
            print(f"- **evaluation** RL goals: {int(rl[rl.vf].goal_reached.sum()) if rl.goal_reached.notna().any() else 'n/a'} of {int(rl.vf.sum())} (VF), "
                  f"largest total {rl[rl.vf].total.max():.1f} (VF) / {rl[~rl.vf].total.max():.1f} (no VF); mean horizon {rl[rl.vf].mean_N.mean():.1f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
