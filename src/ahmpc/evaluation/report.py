"""Metrics and the results page, computed from the saved evaluation records only.

Inputs (all written by earlier pipeline stages):

* ``reports/eval/<system>_fixed_episodes.csv`` (stage ``evaluate_fixed_horizons``) and
  ``reports/eval/<system>_rl_episodes.csv`` (stage ``evaluate_horizon_policy``): one row per
  (policy, vf, seed, episode);
* ``reports/rl/<system>_curve.csv`` (stage ``train_horizon_policy``): test-set cost during
  training;
* ``reports/timings/*.json`` (every stage's wall time) and, if present, ``reports/bench/mpc.json``.

Outputs: ``reports/metrics.json`` (for ``dvc metrics``) and ``reports/results.md``.

Conventions, used everywhere below:

* a policy's mean cost is the mean over its test episodes; for the RL policy the mean over
  seeds of the per-seed means (identical when every seed has the same episodes);
* std over episodes and std over seeds are sample standard deviations (``ddof = 1``);
* improvements are ``(reference - new) / reference * 100``: positive when ``new`` is cheaper;
* ``convergence_steps``: see :func:`convergence_step`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahmpc.config import SYSTEMS, Config

PARTS = ("performance", "computation", "constraint", "total")
CONVERGENCE_TOL = 0.05
RL = "RL"
SYSTEM_TITLES = {"cart_pendulum": "Cart-pendulum", "collision_avoidance": "Collision avoidance"}
FIGURES = {  # name -> caption, in the order of the results page
    "test_costs": "Test-set mean episode cost per policy, split into its parts, with the value function (paper Fig. 3).",
    "vf_improvement": "Improvement of the total test cost from adding the value function as terminal cost (paper Fig. 2).",
    "training_curves": "Test-set cost of the RL policy during training, mean and one std over seeds (paper Fig. 4).",
    "ca_episode": "A collision-avoidance test episode: true and projected obstacles, RL and best fixed horizon (paper Fig. 1).",
    "solve_time": "Measured MPC solve time against the horizon N, all test steps (not measured in the paper).",
    "rl_horizons": "The horizon the RL policy chooses along test episodes, next to the state that explains it.",
    "ablations": "Design choices of the unicycle MPC: NLP solver (cost and solve time) and value-function features.",
}
MAIN_FIGURE = "test_costs"


# ----------------------------------------------------------------------------- inputs
def require(path: Path, stage: str) -> Path:
    """``path`` if it exists, else a FileNotFoundError naming the stage that writes it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: it is written by the pipeline stage `{stage}` "
                                f"(run `dvc repro {stage}`)")
    return path


def episodes_csv(root: Path, system: str, kind: str) -> tuple[Path, str]:
    """Path of an episode table and the stage that writes it (``kind``: 'fixed' or 'rl')."""
    if kind == "fixed":
        return Path(root) / "reports" / "eval" / f"{system}_fixed_episodes.csv", f"evaluate_fixed_horizons@{system}"
    return Path(root) / "reports" / "eval" / f"{system}_rl_episodes.csv", "evaluate_horizon_policy"


def load_episodes(root: Path, system: str) -> pd.DataFrame:
    """Fixed-horizon and RL episode rows of ``system`` in one frame."""
    frames = []
    for kind in ("fixed", "rl"):
        path, stage = episodes_csv(root, system, kind)
        frames.append(pd.read_csv(require(path, stage)))
    eps = pd.concat(frames, ignore_index=True)
    eps["vf"] = eps["vf"].map(_as_bool)
    for col in ("violation", "goal_reached"):
        eps[col] = eps[col].map(_as_bool)
    eps["policy"] = eps["policy"].astype(str)
    return eps


def load_ablations(root: Path) -> pd.DataFrame:
    """Episode table of the stage ``ablations`` (collision avoidance)."""
    path = Path(root) / "reports" / "ablations" / "collision_avoidance_episodes.csv"
    df = pd.read_csv(require(path, "ablations"))
    for col in ("violation", "goal_reached", "vf"):
        df[col] = df[col].map(_as_bool)
    return df


def ablation_stats(df: pd.DataFrame) -> pd.DataFrame:
    """Per (ablation, variant, horizon): mean and std of the episode total, counts, solve time."""
    g = df.groupby(["ablation", "variant", "N_fixed"], sort=False)
    return g.agg(total=("total", "mean"), total_sd=("total", _sd), violations=("violation", "sum"),
                 goals=("goal_reached", "sum"), solve_ms=("mean_solve_time_ms", "mean"),
                 episodes=("total", "size")).reset_index()


def ablation_table(stats: pd.DataFrame, ablation: str) -> str:
    """Markdown: one row per horizon, per variant the mean total (± std), goals and solve time."""
    st = stats[stats.ablation == ablation]
    variants = list(dict.fromkeys(st.variant))
    head = "| N | " + " | ".join(f"{v}: total | {v}: goals | {v}: solve ms" for v in variants) + " |"
    lines = [head, "|---:|" + "---:|---:|---:|" * len(variants)]
    for N in sorted(st.N_fixed.unique()):
        cells = []
        for v in variants:
            r = st[(st.variant == v) & (st.N_fixed == N)]
            if r.empty:
                cells += ["–"] * 3
                continue
            r = r.iloc[0]
            cells += [f"{_fmt(r.total)} ± {_fmt(r.total_sd)}", f"{int(r.goals)}/{int(r.episodes)}", _fmt(r.solve_ms)]
        lines.append(f"| {N} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def load_curve(root: Path, system: str) -> pd.DataFrame:
    path = require(Path(root) / "reports" / "rl" / f"{system}_curve.csv", "train_horizon_policy")
    return pd.read_csv(path)


def _as_bool(v: Any) -> bool:
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "yes")
    return bool(v)


# ------------------------------------------------------------------------- policies
def horizon_of(policy: str) -> int | None:
    """``'N=10'`` -> 10, ``'RL'`` -> None."""
    return int(policy.split("=", 1)[1]) if policy.startswith("N=") else None


def policy_order(policies) -> list[str]:
    """Fixed horizons ascending, then RL (and anything else) last."""
    policies = list(dict.fromkeys(str(p) for p in policies))
    fixed = sorted((p for p in policies if horizon_of(p) is not None), key=horizon_of)
    return fixed + [p for p in policies if horizon_of(p) is None]


def _sd(values) -> float:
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
            row: dict[str, Any] = {"policy": policy, "vf": vf, "N_fixed": horizon_of(policy),
                                   "episodes": len(d), "seeds": d.seed.nunique()}
            for part in PARTS + ("mean_N", "mean_solve_time_ms"):
                seed_means = by_seed[part].mean()
                row[f"{part}_mean"] = float(seed_means.mean())
                row[f"{part}_std"] = _sd(d[part])
                row[f"{part}_seed_std"] = _sd(seed_means) if policy == RL else math.nan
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


# -------------------------------------------------------------------------- metrics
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


# --------------------------------------------------------------------- results page
def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    v = float(v)
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    if abs(v) >= 100:
        return f"{v:.1f}"
    return f"{v:.{digits}g}" if abs(v) < 1 else f"{v:.2f}"


def _pct(v: Any) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{v:+.1f} %"


def _cost_cell(row: pd.Series, part: str) -> str:
    cell = f"{_fmt(row[f'{part}_mean'])} ± {_fmt(row[f'{part}_std'])}"
    if row.name[0] == RL and math.isfinite(row[f"{part}_seed_std"]):
        cell += f" (± {_fmt(row[f'{part}_seed_std'])})"
    return cell


def policy_table(stats: pd.DataFrame, system: str) -> str:
    goals = system == "collision_avoidance"
    head = ["policy", "VF", "performance", "computation", "constraint", "total", "violations"]
    head += ["goals", "time-outs"] if goals else []
    head += ["mean N", "solve ms"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (policy, vf), row in stats.iterrows():
        n = int(row["episodes"])
        cells = [f"**{policy}**" if policy == RL else policy, "yes" if vf else "no"]
        cells += [_cost_cell(row, p) for p in PARTS]
        cells.append(f"{int(row['violations'])}/{n}")
        if goals:
            cells += [f"{int(row['goals'])}/{n}", f"{int(row['timeouts'])}/{n}"]
        cells += [_fmt(row["mean_N_mean"]), _fmt(row["mean_solve_time_ms_mean"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def findings(metrics: dict[str, dict], stats: dict[str, pd.DataFrame]) -> list[tuple[str, str, str]]:
    """(paper finding, paper, ours) for every finding of SPEC section 5; 'ours' from the data."""
    rows: list[tuple[str, str, str]] = []
    names = [s for s in SYSTEMS if s in metrics]

    def per_system(fn) -> str:
        return "; ".join(f"{SYSTEM_TITLES[s]}: {fn(s, metrics[s], stats[s])}" for s in names)

    def beats(s, m, st) -> str:
        totals = policy_totals(st, True)
        rank = list(totals.sort_values().index).index(RL) + 1 if RL in totals.index else None
        verdict = "yes" if m["rl_beats_all_fixed"] else "no"
        return f"{verdict} (RL rank {rank} of {len(totals)}, {_fmt(m['rl_cost_mean'])} vs best fixed " \
               f"N={m['best_fixed_horizon']} {_fmt(m['best_fixed_cost'])})"

    rows.append(("RL beats every fixed horizon (with value function)", "yes, both systems", per_system(beats)))

    def gain(s, m, st) -> str:
        return (f"{_pct(m['rl_improvement_pct'])} over the best fixed N={m['best_fixed_horizon']}, "
                f"{_pct(m['rl_improvement_over_second_pct'])} over the second-best fixed "
                f"N={m['second_best_fixed_horizon']}")

    rows.append(("RL improvement over the second-best policy (= the best fixed horizon when RL wins)",
                 "about 4 % (cart-pendulum), 8 % (collision avoidance)", per_system(gain)))

    if "collision_avoidance" in metrics:
        m, st = metrics["collision_avoidance"], stats["collision_avoidance"]
        rows.append(("Best fixed horizon for collision avoidance", "N=10",
                     f"N={m['best_fixed_horizon']} (cost {_fmt(m['best_fixed_cost'])}; second N="
                     f"{m['second_best_fixed_horizon']}, {_fmt(m['second_best_fixed_cost'])})"))
        cells = []
        for vf in (True, False):
            key = ("N=5", vf)
            if key in st.index:
                r = st.loc[key]
                n = int(r["episodes"])
                cells.append(f"{'with' if vf else 'without'} VF: goal {int(r['goals'])}/{n}, stuck (time-out) "
                             f"{int(r['timeouts'])}/{n}, collisions {int(r['violations'])}/{n}")
        rows.append(("N=5 gets stuck in front of large obstacles (collision avoidance); the value function "
                     "mitigates it", "stays still in front of obstacles, VF helps somewhat",
                     "; ".join(cells) if cells else "N=5 not evaluated"))

    def vf_peak(s, m, st) -> str:
        vf = {k: v for k, v in m["vf_improvement_pct"].items() if k != RL and v is not None and math.isfinite(v)}
        if not vf:
            return "–"
        peak = max(vf, key=vf.get)
        jump = abrupt_change(policy_totals(st, False))
        where = f"; sharpest change of the cost without VF between N={jump[0]} and N={jump[1]} " \
                f"({_fmt(jump[2])})" if jump else ""
        safe = [p for p in policy_order(st.xs(False, level="vf").index)
                if horizon_of(p) is not None and int(st.loc[(p, False), "violations"]) == 0]
        safe_txt = f"; shortest horizon without violations (no VF): {safe[0]}" if safe else \
            "; every fixed horizon violates without VF"
        return f"largest at N={peak} ({_pct(vf[peak])}){where}{safe_txt}"

    rows.append(("The value function helps most near the horizon where performance changes abruptly",
                 "cart-pendulum: horizons near the minimum that stabilises; collision avoidance: the shortest",
                 per_system(vf_peak)))

    def short_long(s, m, st) -> str:
        shorts, longs = short_long_split([int(k) for k in m["fixed_costs"]])
        if not longs:
            return "–"
        return (f"N≤{max(shorts)}: {_pct(m['vf_improvement_short_mean_pct'])} vs N≥{min(longs)}: "
                f"{_pct(m['vf_improvement_long_mean_pct'])} (mean VF improvement)")

    rows.append(("Long horizons benefit least from the value function", "yes, both systems", per_system(short_long)))

    def rl_vf(s, m, st) -> str:
        totals = policy_totals(st, False)
        rank = list(totals.sort_values().index).index(RL) + 1 if RL in totals.index else None
        return f"VF improvement of RL {_pct(m['vf_improvement_pct'].get(RL))}; RL without VF ranks {rank} of " \
               f"{len(totals)} policies without VF"

    rows.append(("RL benefits little from the value function, and is the best policy even without it",
                 "yes", per_system(rl_vf)))

    def conv(s, m, st) -> str:
        c = m["convergence_steps"]
        return ("not converged (last evaluations differ by more than "
                f"{100 * m['convergence_tolerance']:.0f} %)") if c is None else f"{c:,} steps"

    rows.append(("RL converges within about 15k steps", "about 15k steps, both systems", per_system(conv)))
    return rows


def load_timings(root: Path) -> list[dict[str, Any]]:
    rows = []
    for path in sorted((Path(root) / "reports" / "timings").glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        rows.append({"stage": data.get("stage", path.stem), "wall_s": float(data.get("wall_s", math.nan))})
    return rows


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "–"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def timings_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "_No stage timings found in `reports/timings/`._"
    lines = ["| stage | wall time (s) | h:mm:ss |", "|---|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['stage']} | {r['wall_s']:.1f} | {_hms(r['wall_s'])} |")
    total = sum(r["wall_s"] for r in rows if math.isfinite(r["wall_s"]))
    lines.append(f"| **total** | **{total:.1f}** | **{_hms(total)}** |")
    return "\n".join(lines)


def bench_table(path: Path) -> str | None:
    if not Path(path).is_file():
        return None
    data = json.loads(Path(path).read_text())
    cols = ["system", "mode", "N", "solves", "median_ms", "p90_ms", "iterations_median", "success_rate"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in data.get("rows", []):
        lines.append("| " + " | ".join(_fmt(r.get(c)) if isinstance(r.get(c), float) else str(r.get(c, "–"))
                                       for c in cols) + " |")
    return "\n".join(lines)


def render_results(cfg: Config, root: Path, metrics: dict[str, dict], stats: dict[str, pd.DataFrame]) -> str:
    root = Path(root)
    out = ["# Results", "",
           "_This page is generated by the pipeline stage `report` (`python -m ahmpc.stages.report`) from the "
           "saved evaluation records; do not edit it by hand. Every number below is computed from "
           "`reports/eval/`, `reports/rl/` and `reports/timings/`._", "",
           f"![{FIGURES[MAIN_FIGURE]}](figures/{MAIN_FIGURE}.png)", "",
           "## Paper findings against this reproduction", "",
           "| paper finding | paper | ours |", "|---|---|---|"]
    out += [f"| {a} | {b} | {c} |" for a, b, c in findings(metrics, stats)]
    out += ["", f"*Convergence steps*: with `c(s)` the mean over seeds of the test-set total cost at evaluation "
            f"step `s` and `F` the mean of `c` over the last two evaluations, the first evaluation step `s` such "
            f"that `|c(s') - F| <= {100 * CONVERGENCE_TOL:.0f} % · |F|` for every later evaluation `s'`. "
            f"Improvements are `(reference - new) / reference · 100`, positive when the new policy is cheaper; "
            f"the best and second-best fixed horizons are ranked by mean total cost with the value function.", ""]
    for system in SYSTEMS:
        if system not in metrics:
            continue
        m = metrics[system]
        lam = getattr(cfg.horizon_policy, system).lambda_N
        out += [f"## {SYSTEM_TITLES[system]}", "",
                f"Test set: {_n_test_episodes(stats[system])} episodes; computation cost `lambda_N · sum N` with `lambda_N = {lam:g}`. "
                "Cells are mean ± std over episodes; for RL the bracket is the std over seeds of the per-seed "
                "means (the mean is the mean of the seed means). Counts are over all episodes (and seeds).", "",
                policy_table(stats[system], system), "",
                f"- Best fixed horizon (with VF): **N={m['best_fixed_horizon']}**, mean total "
                f"{_fmt(m['best_fixed_cost'])}; second best N={m['second_best_fixed_horizon']}, "
                f"{_fmt(m['second_best_fixed_cost'])}.",
                f"- RL (with VF): {_fmt(m['rl_cost_mean'])} ± {_fmt(m['rl_cost_std'])} (std over seeds), mean "
                f"horizon {_fmt(m['rl_mean_horizon'])}; improvement over the best fixed horizon "
                f"**{_pct(m['rl_improvement_pct'])}**, over the second best {_pct(m['rl_improvement_over_second_pct'])}.",
                f"- RL without VF: {_fmt(m['rl_cost_mean_novf'])}; VF improvement per policy: "
                + ", ".join(f"{('N=' + k) if k != RL else k} {_pct(v)}" for k, v in m["vf_improvement_pct"].items())
                + ".",
                "- Convergence of training: " + (f"{m['convergence_steps']:,} steps" if m["convergence_steps"] is not None
                                                 else "not converged")
                + f" (final test cost {_fmt(m['final_training_cost'])}, mean of the last two evaluations).", ""]
    abl = ablation_stats(load_ablations(root))
    ca = cfg.collision_avoidance
    out += ["## Design choices of the unicycle MPC", "",
            "Stage `ablations` (`reports/ablations/collision_avoidance_episodes.csv`): the test set with fixed "
            "horizons, one design choice changed at a time. Cells: mean ± std of the episode total over the "
            "test episodes, goals reached, mean solve time per step.", "",
            f"**NLP solver**, without value function, so only the solver differs (this study uses "
            f"`{cfg.mpc.collision_avoidance.solver}`):", "", ablation_table(abl, "solver"), "",
            f"**Value-function features** `z` (`collision_avoidance.vf_features`; this study uses `{ca.vf_features}`), "
            f"each value function learned from {cfg.ablations.steps:,} closed-loop steps at its horizon:", "",
            ablation_table(abl, "vf_features"), ""]
    out += ["## Wall time of the stages", "", "Measured on this machine (`reports/timings/*.json`).", "",
            timings_table(load_timings(root)), ""]
    bench = bench_table(root / "reports" / "bench" / "mpc.json")
    if bench:
        out += ["## MPC benchmark", "", "From `reports/bench/mpc.json` (times per solve).", "", bench, ""]
    out += ["## Figures", ""]
    out += [f"- [{name}](figures/{name}.png) ([pdf](figures/{name}.pdf)): {cap}" for name, cap in FIGURES.items()]
    out.append("")
    return "\n".join(out)


def _n_test_episodes(stats: pd.DataFrame) -> int:
    row = stats.iloc[0]
    return int(row["episodes"] // max(1, int(row["seeds"])))


def compute(root: Path, systems=SYSTEMS) -> tuple[dict[str, dict], dict[str, pd.DataFrame]]:
    """Metrics and per-policy statistics of every system from the saved records."""
    metrics, stats = {}, {}
    for system in systems:
        eps = load_episodes(root, system)
        curve = load_curve(root, system)
        stats[system] = policy_stats(eps)
        metrics[system] = system_metrics(eps, curve, goals=system == "collision_avoidance")
    return metrics, stats


def write_report(cfg: Config, root: Path) -> tuple[Path, Path]:
    """Write ``reports/metrics.json`` and ``reports/results.md``; returns both paths."""
    root = Path(root)
    metrics, stats = compute(root)
    reports = root / "reports"
    reports.mkdir(parents=True, exist_ok=True)
    mpath, rpath = reports / "metrics.json", reports / "results.md"
    mpath.write_text(json.dumps(clean(metrics), indent=1, allow_nan=False) + "\n")
    rpath.write_text(render_results(cfg, root, metrics, stats))
    return rpath, mpath
