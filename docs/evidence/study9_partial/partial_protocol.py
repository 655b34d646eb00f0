"""The protocol's numbers that the finished stages of a study allow, for a study whose
baselines, ablations and report did not run: the report's own :func:`ahmpc.evaluation.metrics.protocol`
(which uses the RL and baseline records where they exist) and its test-set numbers
(:func:`ahmpc.evaluation.metrics.system_metrics`).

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
from ahmpc.evaluation.metrics import protocol, system_metrics
from ahmpc.evaluation.records import BASELINES, Records, load_episodes


def _ci(c) -> str:
    d = c.as_dict()
    return (f"{d['mean_gain']:+.2f} [{d['ci95'][0]:.2f}, {d['ci95'][1]:.2f}] {d['verdict']}; whole runs "
            f"[{d['ci95_whole_runs'][0]:.2f}, {d['ci95_whole_runs'][1]:.2f}] {d['verdict_whole_runs']}")


def main(folder: Path) -> None:
    cfg = load_config("params.yaml").statistics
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
            pr = protocol(Path(tmp), system, cfg)  # the report's protocol, on the records there are
            means = sorted(pr.validation_means.items(), key=lambda kv: kv[1])
            print(f"- best fixed horizon on **validation**: N = {pr.best_N}; validation means "
                  + ", ".join(f"N = {N} {v:.2f}" for N, v in means[:4]))
            # the test-set numbers of metrics.json (the report's system_metrics), of the records there are
            test = load_episodes(tmp, system, kinds=tuple(k for k in kinds if k != BASELINES), episode_set="test")
            curve_path = folder / f"{system}_curve.csv"
            curve = pd.read_csv(curve_path) if curve_path.is_file() else pd.DataFrame(columns=["seed", "step", "total"])
            goals = system == "collision_avoidance"  # the cart-pendulum has no goal
            m = system_metrics(test, curve, goals=goals)
            lowers = m["vf_lowers_fixed_horizons"]
            print(f"- **test**: the value function lowers the paired mean at N = {lowers} ({len(lowers)} of {m['vf_fixed_horizons']})")
            if goals:
                print(f"- **test**: N = 5 with VF, goals by replicate: {m['goals_per_replicate'].get('N=5')}")
                stalls = sum(n for p, n in m["timeouts_novf"].items() if p.startswith("N=") and int(p[2:]) >= 10)
                print(f"- **test**: no VF, N >= 10, time-outs (stalls): {stalls}")
            if curve_path.is_file():
                final = curve[curve.step == curve.step.max()].set_index("seed").total
                print(f"- training curve (test set, seeds {sorted(curve.seed.unique().tolist())}): convergence step "
                      f"{m['convergence_steps']}; late jumps {m['curve_late_jumps']}; final test total by seed "
                      + ", ".join(f"{int(k)} {v:.2f}" for k, v in final.items()))
            for name, c in pr.baselines_vs_best.items():
                print(f"- **evaluation** {name} against N = {pr.best_N}: {_ci(c)}")
            if pr.rl is None:
                continue
            # the per-policy intervals of pr.table share one bootstrap stream over the policies
            # there are: of a study without every policy they differ from the report's; the
            # paired comparisons are seeded per call, as in the report
            for key in ("RL/vf", "RL/novf", f"N={pr.best_N}/vf"):
                print(f"- **evaluation** {key}: mean {pr.scores[key].mean():.2f}")
            print(f"- **evaluation** RL against N = {pr.best_N} (paired gain): {_ci(pr.rl)}")
            print(f"- **evaluation** RL with against without its value function: {_ci(pr.vf_effect['RL'])}")
            ev = load_episodes(tmp, system, kinds=("rl",), episode_set="evaluation")
            rl = ev[ev.kind == "rl"]
            print(f"- **evaluation** RL with its value function, per seed: "
                  + ", ".join(f"{int(k)} {v:.2f}" for k, v in rl[rl.vf].groupby("seed").total.mean().items()))
            print(f"- **evaluation** RL goals: {int(rl[rl.vf].goal_reached.sum()) if system == 'collision_avoidance' else 'n/a (no goal)'} of {int(rl.vf.sum())} (VF), "
                  f"largest total {rl[rl.vf].total.max():.1f} (VF) / {rl[~rl.vf].total.max():.1f} (no VF); mean horizon {rl[rl.vf].mean_N.mean():.1f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
