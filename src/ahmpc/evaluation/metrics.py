"""The numbers of ``reports/metrics.json``, per system, from the evaluation records.

:func:`compute` loads the records (:mod:`ahmpc.evaluation.records`) and applies
:mod:`ahmpc.evaluation.statistics`; :func:`clean` makes the result plain JSON.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahmpc.config import SYSTEMS
from ahmpc.evaluation.records import RL, horizon_of, load_curve, load_episodes, policy_order
from ahmpc.evaluation.statistics import (CONVERGENCE_TOL, convergence_step, improvement_pct, policy_stats,
                                         ranked_fixed, short_long_split, vf_improvement)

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
        "convergence_steps": convergence_step(curve, tol),
        "convergence_tolerance": tol,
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


def compute(root: Path, systems=SYSTEMS) -> tuple[dict[str, dict], dict[str, pd.DataFrame]]:
    """Metrics and per-policy statistics of every system from the saved records."""
    metrics, stats = {}, {}
    for system in systems:
        eps = load_episodes(root, system)
        curve = load_curve(root, system)
        stats[system] = policy_stats(eps)
        metrics[system] = system_metrics(eps, curve, goals=system == "collision_avoidance")
    return metrics, stats
