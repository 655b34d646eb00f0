"""The numbers of ``reports/metrics.json``, per system, from the evaluation records.

:func:`compute` loads the records (:mod:`ahmpc.rollout.records`) and applies
:mod:`ahmpc.analysis.statistics` (the test set, the table against the paper) and, with the
``statistics`` params, :func:`protocol` (the study's own answer with intervals: best fixed
horizon chosen on the validation set, everything else on the evaluation set, by
:mod:`ahmpc.analysis.intervals`); :func:`clean` makes the result plain JSON.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahmpc.config import SYSTEMS, StatisticsConfig
from ahmpc.errors import UserError
from ahmpc.rollout.records import (BASELINES, BEST_VF_PAIR, HEADROOM, ITERATIVE_DEEPENING, KINDS, ORACLE, RL, RL_STEP0,
                                   ROLLOUT, RUN, SUPERVISED, WRITER, Records, horizon_of, load_curve, load_episodes,
                                   policy_order, require)
from ahmpc.analysis.statistics import (CONVERGENCE_TOL, convergence_step, curve_jumps, improvement_pct, per_replicate,
                                         policy_stats, ranked_fixed, short_long_split, vf_improvement, vf_lowers_fixed)

def system_metrics(eps: pd.DataFrame, curve: pd.DataFrame, tol: float = CONVERGENCE_TOL,
                   goals: bool = True) -> dict[str, Any]:
    """Every number of ``metrics.json`` for one system (plain Python, NaN kept; see :func:`clean`).

    ``goals``: also count goals reached and time-outs per policy (collision avoidance only: the
    cart-pendulum has no goal, every episode without a violation runs to its time limit).
    """
    stats = policy_stats(eps)
    ranked = ranked_fixed(stats, True)
    best, second = (ranked + [(None, math.nan)] * 2)[:2]
    rl = stats.loc[(RL, True)] if (RL, True) in stats.index else None
    rl_novf = stats.loc[(RL, False)] if (RL, False) in stats.index else None
    rl_mean = float(rl["total_mean"]) if rl is not None else math.nan
    vf = vf_improvement(stats)
    shorts, longs = short_long_split([horizon_of(p) for p, _ in ranked])
    vf_lowers, vf_compared = vf_lowers_fixed(vf)
    out: dict[str, Any] = {
        "best_fixed_horizon": horizon_of(best[0]) if best[0] else None,
        "best_fixed_cost": best[1],
        "second_best_fixed_horizon": horizon_of(second[0]) if second[0] else None,
        "second_best_fixed_cost": second[1],
        "rl_cost_mean": rl_mean,
        "rl_cost_std": float(rl["total_seed_std"]) if rl is not None else math.nan,
        "rl_improvement_pct": improvement_pct(best[1], rl_mean),
        "rl_improvement_over_second_pct": improvement_pct(second[1], rl_mean),
        "rl_cost_mean_novf": float(rl_novf["total_mean"]) if rl_novf is not None else math.nan,
        "vf_improvement_pct": {(str(horizon_of(p)) if horizon_of(p) is not None else p): v for p, v in vf.items()},
        "vf_improvement_short_mean_pct": _mean([vf.get(f"N={n}", math.nan) for n in shorts]),
        "vf_improvement_long_mean_pct": _mean([vf.get(f"N={n}", math.nan) for n in longs]),
        "vf_lowers_fixed_horizons": vf_lowers,
        "vf_fixed_horizons": vf_compared,
        "convergence_steps": convergence_step(curve, tol),
        "convergence_tolerance": tol,
        "curve_late_jumps": curve_jumps(curve),
        "rl_mean_horizon": float(rl["mean_N_mean"]) if rl is not None else math.nan,
        "rl_beats_all_fixed": bool(rl is not None and ranked and rl_mean < ranked[0][1]),
        "fixed_costs": {str(horizon_of(p)): c for p, c in ranked_fixed(stats, True)},
        "fixed_costs_novf": {str(horizon_of(p)): c for p, c in ranked_fixed(stats, False)},
        "final_training_cost": _final_curve_cost(curve),
    }
    counts = [("violations", "violations"), ("episodes", "episodes")]
    counts += [("goals_reached", "goals"), ("timeouts", "timeouts")] if goals else []
    for key, col in counts:
        for vf_flag, suffix in ((True, ""), (False, "_novf")):
            sub = stats.xs(vf_flag, level="vf") if vf_flag in stats.index.get_level_values("vf") else None
            out[key + suffix] = {} if sub is None else {p: int(sub.loc[p, col]) for p in policy_order(sub.index)}
    out["episodes_per_replicate"] = per_replicate(eps)
    if goals:
        out["goals_per_replicate"] = per_replicate(eps, "goal_reached")
    return out


def _final_curve_cost(curve: pd.DataFrame) -> float:
    c = curve.groupby("step")["total"].mean().sort_index()
    return float(c.iloc[-2:].mean()) if len(c) else math.nan


def _mean(values) -> float:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    return float(v.mean()) if v.size else math.nan


def clean(obj: Any) -> Any:
    """Plain JSON: numpy scalars to Python, NaN/inf to None, tuple to list, keys to str."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    return obj


def with_oracle(eps: pd.DataFrame) -> pd.DataFrame:
    """``eps`` and, per value-function setting, the per-episode oracle's rows: in every episode the
    full rows of the fixed horizon that was cheapest in hindsight (mean over its replicates; ties:
    the shorter; :func:`ahmpc.analysis.intervals.oracle_per_episode`), relabelled ``oracle``."""
    from ahmpc.analysis import intervals as st

    frames = [eps]
    fixed = eps[eps.kind == "fixed"]
    for vf in (True, False):
        d = fixed[fixed.vf == vf]
        if d.empty:
            continue
        chosen = st.oracle_per_episode(d, run="replicate")[["episode", "N_fixed"]].drop_duplicates()
        frames.append(d.merge(chosen, on=["episode", "N_fixed"]).assign(policy=ORACLE, kind=ORACLE))
    return pd.concat(frames, ignore_index=True)


def compute(root: Path, systems=SYSTEMS, statistics: StatisticsConfig | None = None
            ) -> tuple[dict[str, dict], dict[str, pd.DataFrame], dict[str, Protocol]]:
    """Metrics, per-policy test-set statistics and (given ``statistics``) the :class:`Protocol`
    of every system from the saved records; the protocol's numbers are in the metrics too."""
    metrics, stats, protocols = {}, {}, {}
    for system in systems:
        eps = load_episodes(root, system)
        curve = load_curve(root, system)
        stats[system] = policy_stats(with_oracle(eps))
        metrics[system] = system_metrics(eps, curve, goals=system == "collision_avoidance")
        if statistics is not None:
            why = protocol_inputs_missing(root, system)
            if why is None:
                protocols[system] = protocol(root, system, statistics)
                metrics[system].update(protocol_metrics(protocols[system], statistics))  # its keys are new ones
                diagnostics = learner_diagnostics(root, system, protocols[system].best_N)
                if diagnostics is not None and "rl" in metrics[system]:
                    metrics[system]["rl"].update(diagnostics)
            else:
                metrics[system]["protocol_not_computed"] = why
    return metrics, stats, protocols


# --------------------------------------------------------------------------- the protocol
@dataclass(frozen=True)
class Protocol:
    """The study's answer for one system, with intervals (``statistics`` params, rliable).

    ``best_N`` is chosen on the validation set; everything else is measured on ``episode_set``
    (the evaluation set). ``table``: one row per policy (``<policy>/vf|novf``, the oracle
    rows included) of :func:`ahmpc.analysis.intervals.interval_estimates`; ``scores`` its
    ``(runs, episodes)`` matrices; ``validation_means`` every fixed horizon's mean validation
    total (the choice of ``best_N`` and its margin); ``rl`` the paired comparison of RL against the best fixed
    horizon, ``vf_effect`` per fixed horizon and RL the paired comparison with against without
    value function, ``gap`` the share of the oracle's headroom RL closes, ``rl_vs`` RL against the
    other references (the best value-function pair, iterative deepening), ``rollout_gap`` the share of
    the rollout bound's headroom over the best fixed horizon that RL closes, ``rl_vs_step0`` RL's
    kept checkpoint against its own step-0 checkpoint (the untrained actor; paired by episode and
    seed; ``None`` without its records), ``checkpoint_set`` the set the checkpoint was chosen on
    (:func:`checkpoint_set`). A study whose RL or
    baseline stages have not run yet gets the rest: ``rl`` and ``gap`` are ``None`` without RL
    records, ``baselines_vs_best`` holds only the policies that have records (:attr:`complete`).
    """

    episode_set: str
    best_N: int
    scores: dict[str, np.ndarray]
    table: pd.DataFrame
    rl: Any
    gap: Any
    baselines_vs_best: dict[str, Any]
    vf_effect: dict[str, Any]
    validation_means: dict[int, float]
    rl_vs: dict[str, Any]
    rollout_gap: Any
    rl_vs_step0: Any = None
    checkpoint_set: str | None = None

    @property
    def complete(self) -> bool:
        """Every policy of the study has records (what the results page and metrics need)."""
        return self.rl is not None and set(self.baselines_vs_best) == set(REFERENCES)


REFERENCES = (ORACLE, ITERATIVE_DEEPENING, SUPERVISED, BEST_VF_PAIR, ROLLOUT)  # compared with the best fixed horizon
EVALUATED = (BASELINES, HEADROOM)  # the kinds of records besides fixed horizons and RL


def score_matrices_of(eps: pd.DataFrame) -> dict[str, np.ndarray]:
    """Score matrices of an episode table of one set: runs are replicates for fixed horizons and
    baselines (:data:`records.RUN`), seeds for RL; the per-episode oracle of the fixed horizons
    (with and without value function) added as ``oracle/vf``, ``oracle/novf``."""
    from ahmpc.analysis import intervals as st

    scores: dict[str, np.ndarray] = {}
    for kind, d in eps.groupby("kind", sort=False):
        scores.update(st.score_matrices(d, run=RUN.get(kind, "replicate")))
    fixed = eps[eps.kind == "fixed"]
    for vf in (True, False):
        d = fixed[fixed.vf == vf]
        if not d.empty:
            scores.update(st.score_matrices(st.oracle_per_episode(d, run="replicate"), run="seed"))
    return scores


def validation_fixed(root: Path, system: str) -> pd.DataFrame:
    """The validation-set rows of the fixed horizons with value function (what the choice reads)."""
    validation = load_episodes(root, system, kinds=("fixed",), episode_set="validation")
    if validation.empty:
        raise ValueError(f"{system}: no validation-set rows in the fixed-horizon records (rerun evaluate_fixed_horizons)")
    return validation[validation.vf]


def best_fixed_on_validation(root: Path, system: str) -> int:
    """The fixed horizon (with value function) of the lowest mean validation total (ties: the shorter)."""
    from ahmpc.analysis import intervals as st

    return st.best_fixed_horizon(validation_fixed(root, system), run="replicate")


def profile_scores(root: Path, system: str, episode_set: str = "evaluation") -> dict[str, np.ndarray]:
    """The policies the performance profile shows (with value function, on ``episode_set``): RL,
    the best fixed horizon (chosen on validation), the per-episode oracle and the two baselines."""
    best_N = best_fixed_on_validation(root, system)
    scores = score_matrices_of(load_episodes(root, system, kinds=(*KINDS, BASELINES), episode_set=episode_set))
    return {f"{name}/vf": scores[f"{name}/vf"] for name in (RL, f"N={best_N}", ORACLE, ITERATIVE_DEEPENING, SUPERVISED)}


def protocol_inputs_missing(root: Path, system: str, evaluated: tuple[str, ...] = EVALUATED) -> str | None:
    """Why :func:`protocol` cannot run on the records under ``root`` (``None``: it can): a missing
    baselines table, or tables without the validation and evaluation sets' rows."""
    rec = Records(root)
    for kind, sets in (("fixed", ("validation", "evaluation")), ("rl", ("evaluation",)),
                       *((k, ("evaluation",)) for k in evaluated)):
        path = rec.episodes(system, kind)
        if not path.is_file():
            return f"{path} not found (stage `{WRITER[kind].format(system=system)}`)"
        have = set(pd.read_csv(path, usecols=lambda c: c == "set").get("set", pd.Series(dtype=str)))
        if not set(sets) <= have:
            return f"{path} has no rows of the {' and '.join(sets)} set(s) (stage `{WRITER[kind].format(system=system)}`)"
    return None


def protocol(root: Path, system: str, cfg: StatisticsConfig, episode_set: str = "evaluation") -> Protocol:
    """The :class:`Protocol` of ``system`` from its records of every set (validation: the choice).
    The fixed-horizon records are required; RL and baseline records are used where they exist."""
    from ahmpc.analysis import intervals as st

    validation = validation_fixed(root, system)
    best_N = st.best_fixed_horizon(validation, run="replicate")
    validation_means = {int(N): float(v) for N, v in st.fixed_horizon_means(validation, run="replicate").items()}
    rec = Records(root)
    kinds = ("fixed", *(k for k in ("rl", *EVALUATED) if rec.episodes(system, k).is_file()))
    scores = score_matrices_of(load_episodes(root, system, kinds=kinds, episode_set=episode_set))
    boot = {"seed": cfg.seed, "reps": cfg.reps, "confidence": cfg.confidence}
    best = scores[f"N={best_N}/vf"]
    table = st.interval_estimates(scores, **boot)
    has_rl = f"{RL}/vf" in scores
    rl = st.paired_comparison(scores[f"{RL}/vf"], best, **boot) if has_rl else None
    gap = st.gap_closed(scores[f"{RL}/vf"], best, scores["oracle/vf"], **boot) if has_rl else None
    # the rollout's run r is over N*'s own run r (the same value function): whole runs drawn together
    baselines = {name: st.paired_comparison(scores[f"{name}/vf"], best, **boot, paired_runs=name == ROLLOUT)
                 for name in REFERENCES if f"{name}/vf" in scores}
    rl_vs = {name: st.paired_comparison(scores[f"{RL}/vf"], scores[f"{name}/vf"], **boot)
             for name in (BEST_VF_PAIR, ITERATIVE_DEEPENING) if has_rl and f"{name}/vf" in scores}
    rollout_gap = (st.gap_closed(scores[f"{RL}/vf"], best, scores[f"{ROLLOUT}/vf"], **boot)
                   if has_rl and f"{ROLLOUT}/vf" in scores else None)
    vf_effect = {p: st.paired_comparison(scores[f"{p}/vf"], scores[f"{p}/novf"], **boot)
                 for p in policy_order(k.rsplit("/", 1)[0] for k in scores)
                 if f"{p}/vf" in scores and f"{p}/novf" in scores and p != ORACLE}
    return Protocol(episode_set, best_N, scores, table, rl, gap, baselines, vf_effect, validation_means, rl_vs,
                    rollout_gap, rl_vs_step0(scores, boot), checkpoint_set(root, system))


def rl_vs_step0(scores: dict[str, np.ndarray], boot: dict[str, Any]) -> Any:
    """RL's kept checkpoint against its own step-0 checkpoint (:func:`score_matrices_of` keys
    ``RL/vf``, ``RL step 0/vf``), paired by episode and by seed (run ``r`` of both is seed ``r``:
    whole seeds drawn together); ``None`` without both."""
    from ahmpc.analysis import intervals as st

    if f"{RL}/vf" not in scores or f"{RL_STEP0}/vf" not in scores:
        return None
    return st.paired_comparison(scores[f"{RL}/vf"], scores[f"{RL_STEP0}/vf"], **boot, paired_runs=True)


def checkpoint_set(root: Path, system: str) -> str | None:
    """The episode set RL's kept checkpoint was chosen on, from the training summaries
    (``learner.checkpoint``): ``validation``, or ``none`` (the last checkpoint); ``None`` without
    summaries, or ``mixed`` if the seeds differ."""
    path = Records(root).training_summary(system)
    if not path.is_file():
        return None
    rules = {s.get("checkpoint", "last") for s in json.loads(path.read_text())}
    if len(rules) != 1:
        return "mixed"
    return "validation" if rules == {"validation"} else "none"


def protocol_metrics(pr: Protocol, cfg: StatisticsConfig) -> dict[str, Any]:
    """The protocol's numbers in ``metrics.json`` (``ci95``: the ``statistics.confidence`` interval);
    only of a :attr:`Protocol.complete` one (``metrics.json`` has every key or none)."""
    if not pr.complete:
        raise ValueError(f"protocol of the {pr.episode_set} set without RL or baseline records")
    rows = pr.table.set_index("policy")

    def estimate(key: str) -> dict[str, Any]:
        r = rows.loc[key]
        return {"mean": r["mean"], "ci95": [r.mean_lo, r.mean_hi], "iqm": r["iqm"], "iqm_ci95": [r.iqm_lo, r.iqm_hi],
                "runs": int(r.runs), "vs_best_fixed": pr.baselines_vs_best[key.rsplit("/", 1)[0]].as_dict()}

    fixed_vf = [k for k in pr.scores if horizon_of(k.rsplit("/", 1)[0]) is not None and k.endswith("/vf")]
    return {
        "episode_set": pr.episode_set,
        "evaluation_episodes": int(pr.scores[f"{RL}/vf"].shape[1]),
        "vf_replicates": int(min(pr.scores[k].shape[0] for k in fixed_vf)),
        "sac_seeds": int(pr.scores[f"{RL}/vf"].shape[0]),
        "best_fixed_horizon_validation": pr.best_N,
        "fixed_means_validation": pr.validation_means,
        "rl_vs_best_fixed": pr.rl.as_dict(),
        "gap_closed": pr.gap.as_dict(),
        "rl_vs_best_vf_pair": pr.rl_vs[BEST_VF_PAIR].as_dict(),
        "rl_vs_iterative_deepening": pr.rl_vs[ITERATIVE_DEEPENING].as_dict(),
        "rollout_headroom_closed": pr.rollout_gap.as_dict(),
        "rl": {"checkpoint_set": pr.checkpoint_set,
               "vs_step0": pr.rl_vs_step0.as_dict() if pr.rl_vs_step0 is not None else None},
        "baselines": {"oracle_per_episode": estimate(f"{ORACLE}/vf"),
                      "iterative_deepening": estimate(f"{ITERATIVE_DEEPENING}/vf"),
                      "supervised": estimate(f"{SUPERVISED}/vf"),
                      "best_vf_pair": estimate(f"{BEST_VF_PAIR}/vf"),
                      "rollout": estimate(f"{ROLLOUT}/vf")},
        "policies": {r.policy: {"mean": r.mean, "ci95": [r.mean_lo, r.mean_hi], "iqm": r.iqm,
                                "iqm_ci95": [r.iqm_lo, r.iqm_hi], "runs": int(r.runs)} for r in pr.table.itertuples()},
        "vf_effect": {p: c.as_dict() for p, c in pr.vf_effect.items()},
        "bootstrap": {"seed": cfg.seed, "reps": cfg.reps, "confidence": cfg.confidence},
    }


# --------------------------------------------------------------------------- the learner's diagnostics
def state_features(steps: pd.DataFrame) -> list[str]:
    """The step-row columns that describe the state a horizon was chosen in: time, the state
    ``x<i>`` and the plant's diagnostics (reference, clearance, goal distance) where present."""
    xs = sorted((c for c in steps.columns if c.startswith("x") and c[1:].isdigit()), key=lambda c: int(c[1:]))
    return ["t", *xs, *(c for c in ("reference", "clearance", "goal_distance") if c in steps.columns)]


def horizon_distribution(steps: pd.DataFrame, N_star: int, quantiles=(0.05, 0.25, 0.5, 0.75, 0.95)) -> pd.DataFrame:
    """Per seed (and ``all``) the distribution of the horizons RL chose (its step rows, policy
    ``RL`` with value function): quantiles, mean, the share of steps below, at and above ``N*``."""
    d = steps[(steps.policy == RL) & steps.vf]
    groups = [(str(int(s)), g) for s, g in d.groupby("seed")] + [("all", d)]
    rows = []
    for name, g in groups:
        N = g.N.to_numpy(dtype=float)
        row: dict[str, Any] = {"seed": name, "steps": int(N.size), "mean": float(N.mean()) if N.size else math.nan}
        row.update({f"q{int(round(100 * q)):02d}": float(np.quantile(N, q)) if N.size else math.nan for q in quantiles})
        for key, mask in (("below", N < N_star), ("at", N == N_star), ("above", N > N_star)):
            row[f"share_{key}_N_star"] = float(mask.mean()) if N.size else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def horizon_state_correlation(steps: pd.DataFrame, features: list[str] | None = None) -> pd.DataFrame:
    """Spearman's rho between RL's chosen horizon and each state feature (:func:`state_features`),
    per seed over its step rows (policy ``RL`` with value function): one row per feature with the
    mean, smallest and largest rho over seeds and the rho of every seed (NaN where a seed's
    horizon or the feature is constant)."""
    from scipy.stats import spearmanr

    d = steps[(steps.policy == RL) & steps.vf]
    features = state_features(d) if features is None else features
    rows = []
    for f in features:
        per_seed = {}
        for seed, g in d.groupby("seed"):
            a, b = g.N.to_numpy(dtype=float), g[f].to_numpy(dtype=float)
            constant = np.ptp(a) == 0 or np.ptp(b) == 0 if a.size else True
            per_seed[int(seed)] = math.nan if constant else float(spearmanr(a, b).statistic)
        rho = np.array([v for v in per_seed.values() if np.isfinite(v)])
        rows.append({"feature": f, "mean_rho": float(rho.mean()) if rho.size else math.nan,
                     "min_rho": float(rho.min()) if rho.size else math.nan,
                     "max_rho": float(rho.max()) if rho.size else math.nan, "per_seed": per_seed})
    return pd.DataFrame(rows, columns=["feature", "mean_rho", "min_rho", "max_rho", "per_seed"])


COST_PARTS = ("performance", "computation", "constraint")


def loss_breakdown(eps: pd.DataFrame, N_star: int, worst: float = 0.05) -> dict[str, Any] | None:
    """Where RL gains or loses against the best fixed horizon ``N_star`` on an episode table of
    one set (both with value function): per episode the mean over runs (RL seeds, N*'s
    replicates) of each cost part, and the gain N* minus RL (positive: RL cheaper). Returns the
    mean gain of the total and of every part of :data:`COST_PARTS` (they add up to the total's),
    the share of episodes with a violation under each, the share of the total loss carried by the
    ``worst`` fraction of episodes (the most negative gains; ``None`` unless RL loses on the whole)
    and how many episodes that is; ``None`` without rows of both."""
    rl = eps[(eps.policy == RL) & eps.vf]
    fixed = eps[(eps.kind == "fixed") & eps.vf & (eps.N_fixed == N_star)]
    if rl.empty or fixed.empty:
        return None
    cols = ["total", *COST_PARTS]
    a = fixed.groupby("episode")[cols].mean()
    b = rl.groupby("episode")[cols].mean()
    episodes = a.index.intersection(b.index)
    if episodes.empty:
        return None
    gain = a.loc[episodes] - b.loc[episodes]
    k = max(1, math.ceil(worst * len(episodes)))
    total = float(gain.total.sum())
    share = float(gain.total.nsmallest(k).sum() / total) if total < 0 else None
    return {"N_star": N_star, "episodes": int(len(episodes)),
            "mean_gain": {c: float(gain[c].mean()) for c in cols},
            "violation_share": {"RL": float(rl.groupby("episode").violation.mean().loc[episodes].mean()),
                                "N_star": float(fixed.groupby("episode").violation.mean().loc[episodes].mean())},
            "worst": {"fraction": worst, "episodes": k, "share_of_loss": share}}


def learner_diagnostics(root: Path, system: str, N_star: int) -> dict[str, Any] | None:
    """RL's chosen horizons on the evaluation set (its step rows): their distribution per seed
    (:func:`horizon_distribution`, against the best fixed horizon ``N_star``), their Spearman
    correlation with the state (:func:`horizon_state_correlation`) and where its cost differs
    from N*'s (:func:`loss_breakdown`); ``None`` without step rows."""
    from ahmpc.rollout.records import load_steps

    if not Records(root).steps(system, "rl").is_file():
        return None
    steps = load_steps(root, system, kinds=("rl",), episode_set="evaluation")
    summary = Records(root).training_summary(system)
    chosen = ({str(r["seed"]): r.get("chosen_step") for r in json.loads(summary.read_text())}
              if summary.is_file() else {})
    eps = load_episodes(root, system, kinds=("fixed", "rl"), episode_set="evaluation")
    return {"N_star": N_star, "chosen_steps": chosen, "horizon_distribution": horizon_distribution(steps, N_star).to_dict("records"),
            "horizon_state_spearman": horizon_state_correlation(steps).to_dict("records"),
            "loss_breakdown": loss_breakdown(eps, N_star)}


def learner_ablation_results(root: Path, system: str, cfg: Any) -> dict[str, Any] | None:
    """The learner's options (stage ``learner_ablations``) of ``system`` by the selection rule:
    every variant's mean with its interval (runs: seeds), its paired gain over the default and the
    recipe, as the stage decided them (:func:`screen_comparisons`: read from its recipe file, not
    bootstrapped again); ``None`` without the stage's records."""
    from ahmpc.analysis import intervals as st
    from ahmpc.config import LEARNER_ABLATIONS, ablations_of
    from ahmpc.rollout.records import load_learner_ablations

    if not Records(root).learner_ablation_episodes(system).is_file():
        return None
    eps = load_learner_ablations(root, system)
    labels = [a.label for a in ablations_of(LEARNER_ABLATIONS)]
    defaults, cmp, recipe = screen_comparisons(root, system, cfg)
    s = cfg.statistics
    boot = {"seed": s.seed, "reps": s.reps, "confidence": s.confidence}
    scores = st.score_matrices(eps.assign(variant=eps.variant.astype(str)), run="replicate", by=("ablation", "variant"))
    means = st.interval_estimates(scores, **boot)
    means[["ablation", "variant"]] = means.policy.str.split("/", n=1, expand=True)
    # the registry's order of the options, each option's variants in the order of the records
    order = {k: i for i, k in enumerate(dict.fromkeys(zip(eps.ablation, eps.variant.astype(str))))}
    rank = {label: i for i, label in enumerate(labels)}
    means = means.assign(_o=[(rank.get(a, len(rank)), order.get((a, v), 0)) for a, v in zip(means.ablation, means.variant)])
    means = means.sort_values("_o", kind="stable").drop(columns="_o")
    return {"episode_set": cfg.ablations.episode_set, "seeds": sorted(int(r) for r in eps.replicate.unique()),
            "defaults": defaults, "means": means.drop(columns="policy").to_dict("records"),
            "comparisons": cmp, "recipe": recipe}


def screen_comparisons(root: Path, system: str, cfg: Any) -> tuple[dict[str, str], list[dict[str, Any]], dict[str, str]]:
    """The defaults, the paired comparisons of the learner's screen and the recipe the selection rule chose, from
    ``reports/ablations/<system>_learner_recipe.json`` (the stage ``learner_ablations`` wrote it from
    :func:`ahmpc.analysis.statistics.learner_recipe` on the same records, so bootstrapping them
    again would give the same numbers): one row per non-default variant (``ablation``,
    ``variant``, ``default``, ``pairs``, ``gain``, ``gain_lo``, ``gain_hi``, ``verdict``) and, per
    option, the chosen variant, every variant spelt as the records spell it (the file holds the
    params values: ``[]`` for the records' ``()``)."""
    from ahmpc.analysis.intervals import _verdict
    from ahmpc.config import LEARNER_ABLATIONS, ablations_of, to_dict, value_at

    spelt = {a.label: {json.dumps(to_dict(v)): str(v) for v in (*getattr(cfg.ablations, a.option), value_at(cfg, a.path))}
             for a in ablations_of(LEARNER_ABLATIONS)}
    path = require(Records(root).learner_recipe(system), "learner_ablations")
    try:
        options = json.loads(path.read_text())["options"]

        def name(o: dict, value: Any) -> str:
            return spelt[o["ablation"]][json.dumps(value)]

        rows = [{"ablation": o["ablation"], "variant": name(o, v["variant"]), "default": name(o, o["default"]),
                 "pairs": int(v["pairs"]), "gain": float(v["gain"]), "gain_lo": float(v["ci"][0]),
                 "gain_hi": float(v["ci"][1]), "verdict": _verdict(tuple(v["ci"]))}
                for o in options for v in o["variants"]]
        return ({o["ablation"]: name(o, o["default"]) for o in options}, rows,
                {o["ablation"]: name(o, o["chosen"]) for o in options})
    except (ValueError, KeyError, TypeError, IndexError) as exc:  # JSONDecodeError is a ValueError
        raise UserError(f"{path}: not a learner recipe of these params ({type(exc).__name__}: {exc})") from None
