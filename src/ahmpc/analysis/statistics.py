"""Statistics of the evaluation records: per-policy costs, improvements, rankings, convergence.

Conventions, used everywhere:

* a policy's mean cost is the mean over its test episodes; for the RL policy the mean over
  seeds of the per-seed means (identical when every seed has the same episodes); a fixed
  horizon with value function has one run per collection replicate (column ``replicate``),
  its mean is over replicates and episodes (``runs``: seeds x replicates);
* std over episodes and std over seeds are sample standard deviations (``ddof = 1``);
* improvements are ``(reference - new) / reference * 100``: positive when ``new`` is cheaper;
* ``convergence_steps``: see :func:`convergence_step`; the stability of the late training
  curve: :func:`curve_jumps`.

Input frames are those of :mod:`ahmpc.rollout.records` (flags already bool).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from ahmpc.config import ABLATIONS, value_at
from ahmpc.rollout.records import RL, horizon_of, policy_order

PARTS = ("performance", "computation", "constraint", "total")

CONVERGENCE_TOL = 0.05
# the late training curve (:func:`curve_jumps`): from half the training on (15k of 30k steps)
CURVE_LATE_FRACTION = 0.5



def sd(values) -> float:
    """Sample standard deviation (``ddof = 1``); NaN for fewer than two values."""
    values = np.asarray(values, dtype=float)
    return float(np.std(values, ddof=1)) if values.size > 1 else math.nan


def policy_stats(eps: pd.DataFrame) -> pd.DataFrame:
    """One row per (policy, vf): cost parts (mean, std over episodes, std over seed means), counts.

    Columns: ``<part>_mean``, ``<part>_std`` (over all episodes), ``<part>_seed_std`` (std of the
    seed means; NaN for fixed horizons), ``episodes``, ``seeds``, ``violations``, ``goals``,
    ``timeouts`` (neither goal nor violation), ``mean_N``, ``solve_ms``, ``solver_failures``.
    """
    rows = []
    for policy in policy_order(eps.policy.unique()):
        for vf in (True, False):
            d = eps[(eps.policy == policy) & (eps.vf == vf)]
            if d.empty:
                continue
            by_seed = d.groupby("seed")
            runs = d.groupby(["seed", "replicate"]).ngroups if "replicate" in d else d.seed.nunique()
            row: dict[str, Any] = {"policy": policy, "vf": vf, "N_fixed": horizon_of(policy),
                                   "episodes": len(d), "seeds": d.seed.nunique(), "runs": runs}
            for part in PARTS + ("mean_N", "mean_solve_time_ms"):
                seed_means = by_seed[part].mean()
                row[f"{part}_mean"] = float(seed_means.mean())
                row[f"{part}_std"] = sd(d[part])
                row[f"{part}_seed_std"] = sd(seed_means) if policy == RL else math.nan
            row["violations"] = int(d.violation.sum())
            row["goals"] = int(d.goal_reached.sum())
            row["timeouts"] = int((~d.violation & ~d.goal_reached).sum())
            row["solver_failures"] = int(d.solver_failures.sum()) if "solver_failures" in d else 0
            rows.append(row)
    return pd.DataFrame(rows).set_index(["policy", "vf"])


def policy_totals(stats: pd.DataFrame, vf: bool) -> pd.Series:
    """Mean total cost per policy (fixed ascending, then RL) with or without the value function."""
    s = stats.xs(vf, level="vf")["total_mean"]
    return s.reindex([p for p in policy_order(s.index)])


def improvement_pct(reference: float, new: float) -> float:
    """``(reference - new) / reference * 100``: positive when ``new`` costs less."""
    if reference is None or new is None or not np.isfinite(reference) or not np.isfinite(new) or reference == 0:
        return math.nan
    return float((reference - new) / abs(reference) * 100.0)


def ranked_fixed(stats: pd.DataFrame, vf: bool = True) -> list[tuple[str, float]]:
    """Fixed horizons by mean total cost, cheapest first (ties: shorter horizon first)."""
    totals = policy_totals(stats, vf)
    fixed = [(p, float(c)) for p, c in totals.items() if horizon_of(p) is not None and np.isfinite(c)]
    return sorted(fixed, key=lambda pc: (pc[1], horizon_of(pc[0])))


def vf_improvement(stats: pd.DataFrame) -> dict[str, float]:
    """Per policy: improvement in percent of the mean total from adding the value function."""
    with_vf, without = policy_totals(stats, True), policy_totals(stats, False)
    return {p: improvement_pct(without.get(p, math.nan), with_vf[p]) for p in with_vf.index}


def per_replicate(eps: pd.DataFrame, column: str | None = None) -> dict[str, list[int]]:
    """Fixed horizons with value function: the count of the flag ``column`` (e.g. ``goal_reached``;
    ``None``: of episodes) in each collection replicate, replicates in ascending order, so that one
    replicate's failures are not averaged away by the others."""
    d = eps[(eps.kind == "fixed") & eps.vf]
    by = d.groupby(["policy", "replicate"])
    counts = by.size() if column is None else by[column].sum()
    return {p: [int(c) for c in counts.loc[p].sort_index()] for p in policy_order(d.policy.unique())}


def vf_lowers_fixed(vf_pct: dict[str, float]) -> tuple[list[int], int]:
    """From :func:`vf_improvement`: the fixed horizons whose mean total (paired: the same
    episodes) the value function lowers (a positive improvement), and the number of fixed
    horizons compared at all (NaN, no counterpart, counts in neither)."""
    fixed = {horizon_of(p): v for p, v in vf_pct.items() if horizon_of(p) is not None and np.isfinite(v)}
    return sorted(n for n, v in fixed.items() if v > 0), len(fixed)


def vf_improvement_per_seed(eps: pd.DataFrame) -> pd.Series:
    """RL only: the value-function improvement of every seed (for error bars)."""
    d = eps[eps.policy == RL].groupby(["seed", "vf"]).total.mean().unstack("vf")
    if True not in d or False not in d:
        return pd.Series(dtype=float)
    return pd.Series({s: improvement_pct(r[False], r[True]) for s, r in d.iterrows()})


def convergence_step(curve: pd.DataFrame, tol: float = CONVERGENCE_TOL, column: str = "total") -> int | None:
    """First evaluation step after which the mean-over-seeds test cost stays within ``tol``.

    ``c(s)`` is the mean over seeds of ``column`` at evaluation step ``s``; the final value
    ``F`` is the mean of ``c`` at the last two evaluation steps; the result is the smallest
    ``s`` with ``|c(s') - F| <= tol * |F|`` for every evaluation step ``s' >= s``. ``None``
    when there are fewer than two evaluations or the last one is itself off by more than ``tol``.
    """
    c = curve.groupby("step")[column].mean().sort_index()
    if len(c) < 2:
        return None
    final = float(c.iloc[-2:].mean())
    inside = (c - final).abs() <= tol * abs(final)
    if not inside.iloc[-1]:
        return None
    outside = np.flatnonzero(~inside.to_numpy())
    first = 0 if outside.size == 0 else int(outside[-1]) + 1
    return int(c.index[first])


def curve_jumps(curve: pd.DataFrame, from_fraction: float = CURVE_LATE_FRACTION,
                column: str = "total") -> dict[str, Any]:
    """How much the late training curve jumps from one evaluation to the next.

    The late curve is every evaluation at a step ``>= from_fraction`` of the last evaluation
    step. A jump between consecutive evaluations ``a``, ``b`` is ``max(a, b) / min(a, b)``
    (``inf`` when one is 0 and the other not, 1 when both are). Returned: ``from_step``,
    ``mean_curve`` (the largest jump of the mean-over-seeds curve, and the step where it lands),
    ``worst_seed`` (the largest jump of any single seed's curve: ratio, step, seed),
    ``evaluations`` (evaluation steps in the late curve). Ratios are ``None`` when the late
    curve has fewer than two evaluations.
    """
    def largest(c: pd.Series) -> tuple[float | None, int | None]:
        c = c.sort_index()
        c = c[c.index >= start]
        if len(c) < 2:
            return None, None
        a, b = c.to_numpy()[:-1], c.to_numpy()[1:]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(hi == lo, 1.0, hi / lo)
        i = int(np.argmax(ratio))
        return float(ratio[i]), int(c.index[i + 1])

    steps = curve["step"]
    start = from_fraction * float(steps.max()) if len(steps) else 0.0
    mean_ratio, mean_step = largest(curve.groupby("step")[column].mean())
    worst: dict[str, Any] = {"ratio": None, "step": None, "seed": None}
    for seed, sub in curve.groupby("seed"):
        ratio, step = largest(sub.set_index("step")[column])
        if ratio is not None and (worst["ratio"] is None or ratio > worst["ratio"]):
            worst = {"ratio": ratio, "step": step, "seed": int(seed)}
    late = int((curve.groupby("step").size().index >= start).sum()) if len(steps) else 0
    return {"from_step": int(math.ceil(start)), "evaluations": late,
            "mean_curve": {"ratio": mean_ratio, "step": mean_step},
            "worst_seed": worst}


def abrupt_change(totals: pd.Series) -> tuple[int, int, float] | None:
    """Adjacent fixed horizons (a, b) whose mean totals differ most, and that difference."""
    fixed = [(horizon_of(p), float(c)) for p, c in totals.items() if horizon_of(p) is not None]
    if len(fixed) < 2:
        return None
    best = max(zip(fixed[:-1], fixed[1:]), key=lambda ab: abs(ab[1][1] - ab[0][1]))
    return best[0][0], best[1][0], best[1][1] - best[0][1]


def short_long_split(horizons: list[int]) -> tuple[list[int], list[int]]:
    """Lower and upper half of the horizon sweep (the middle one, if odd, counts as short)."""
    horizons = sorted(horizons)
    k = math.ceil(len(horizons) / 2)
    return horizons[:k], horizons[k:]


# ablation label (stage ``ablations``) -> what it varies and the params.yaml key of its default
ABLATION_TITLES = {a.label: (a.title, a.path) for a in ABLATIONS}


def ablation_defaults(cfg: Any) -> dict[str, str]:
    """Per ablation label, the variant ``params.yaml`` uses (as the ``variant`` column spells it)."""
    return {a.label: str(value_at(cfg, a.path)) for a in ABLATIONS}


def ablation_stats(df: pd.DataFrame) -> pd.DataFrame:
    """Per (ablation, variant, horizon): mean and std of the episode total, counts, solve time."""
    df = df.assign(variant=df.variant.astype(str))
    g = df.groupby(["ablation", "variant", "N_fixed"], sort=False)
    return g.agg(total=("total", "mean"), total_sd=("total", sd), violations=("violation", "sum"),
                 goals=("goal_reached", "sum"), solve_ms=("mean_solve_time_ms", "mean"),
                 episodes=("total", "size")).reset_index()


def chosen_recipe(comparisons: pd.DataFrame, defaults: dict[str, str]) -> dict[str, str]:
    """The selection rule on a table of :func:`ahmpc.analysis.intervals.ablation_comparisons`: per
    ablation of ``defaults``, the variant whose paired gain over the default has its interval above
    0 (``gain_lo > 0``; of several, the largest gain), else the default."""
    recipe = dict(defaults)
    for ablation, rows in comparisons.groupby("ablation", sort=False):
        better = rows[rows.gain_lo > 0]
        if not better.empty:
            recipe[ablation] = str(better.sort_values("gain", ascending=False, kind="stable").variant.iloc[0])
    return recipe


def learner_recipe(episodes: pd.DataFrame, cfg: Any) -> tuple[dict[str, str], pd.DataFrame, dict[str, str]]:
    """The learner's options scored by the selection rule, on the episode table of the stage
    ``learner_ablations``: the defaults of ``cfg`` (ablation label -> variant as the records spell
    it), the paired comparisons (:func:`ahmpc.analysis.intervals.ablation_comparisons`, runs:
    seeds, bootstrap of ``statistics``) and the chosen recipe (:func:`chosen_recipe`). The stage
    writes its recipe file and the report its table from this one function."""
    from ahmpc.analysis.intervals import ablation_comparisons
    from ahmpc.config import LEARNER_ABLATIONS, ablations_of

    labels = [a.label for a in ablations_of(LEARNER_ABLATIONS)]
    defaults = {k: v for k, v in ablation_defaults(cfg).items() if k in labels}
    s = cfg.statistics
    cmp = ablation_comparisons(episodes, defaults, seed=s.seed, reps=s.reps, confidence=s.confidence)
    return defaults, cmp, chosen_recipe(cmp, defaults)
