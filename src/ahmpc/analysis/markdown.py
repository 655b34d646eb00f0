"""The generated results page ``reports/results.md`` (Markdown tables and text).

Every number comes from :mod:`ahmpc.analysis.metrics` / :mod:`ahmpc.analysis.statistics`
or from the records (:mod:`ahmpc.rollout.records`); nothing here computes a statistic.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from fnmatch import fnmatch
from pathlib import Path
from typing import Any

import pandas as pd

from ahmpc.analysis.intervals import ablation_comparisons
from ahmpc.config import ABLATIONS_WITHOUT_VALUE_FUNCTION, SYSTEMS, Config
from ahmpc.rollout.records import (BEST_VF_PAIR, ITERATIVE_DEEPENING, ORACLE, RL, ROLLOUT, SUPERVISED, Records, horizon_of, load_ablations,
                                      load_timings, policy_order)
from ahmpc.analysis.statistics import (ABLATION_TITLES, CONVERGENCE_TOL, PARTS, abrupt_change, ablation_defaults,
                                         ablation_stats, policy_totals,
                                         short_long_split)

BENCH_DIR = Path("reports/bench")  # the MPC benchmarks, one folder per machine kind (ahmpc.tools.machine_kind)

SYSTEM_TITLES = {"cart_pendulum": "Cart-pendulum", "collision_avoidance": "Collision avoidance"}

FIGURES = {  # name -> caption, in the order of the results page
    "test_costs": "Test-set mean episode cost per policy, split into its parts, with the value function (paper Fig. 3).",
    "vf_improvement": "Improvement of the total test cost from adding the value function as terminal cost (paper Fig. 2).",
    "training_curves": "Test-set cost of the RL policy during training, mean and one std over seeds (paper Fig. 4).",
    "ca_episode": "A collision-avoidance test episode: true and projected obstacles, RL and best fixed horizon (paper Fig. 1).",
    "solve_time": "Measured MPC solve time against the horizon N, all test steps (not measured in the paper).",
    "rl_horizons": "The horizon the RL policy chooses along test episodes, next to the state that explains it.",
    "ablations": "Design choices of the unicycle MPC on the validation episodes: NLP solver (cost and solve time) and value-function design.",
}

MAIN_FIGURE = "test_costs"



def fmt(v: Any, digits: int = 3) -> str:
    """A number for a table cell: 3 significant digits below 1, fewer above; NaN/None as ``–``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    v = float(v)
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    if abs(v) >= 100:
        return f"{v:.1f}"
    return f"{v:.{digits}g}" if abs(v) < 1 else f"{v:.2f}"


def pct(v: Any) -> str:
    """A signed percentage, e.g. ``+4.2 %``."""
    return "–" if v is None or not math.isfinite(v) else f"{v:+,.1f} %"


def share(v: Any) -> str:
    """A fraction as an unsigned percentage, e.g. ``0.042`` -> ``4.2 %``."""
    return "–" if v is None or not math.isfinite(v) else f"{100 * v:.1f} %"


def _cost_cell(row: pd.Series, part: str) -> str:
    cell = f"{fmt(row[f'{part}_mean'])} ± {fmt(row[f'{part}_std'])}"
    if row.name[0] == RL and math.isfinite(row[f"{part}_seed_std"]):
        cell += f" (± {fmt(row[f'{part}_seed_std'])})"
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
        cells += [fmt(row["mean_N_mean"]), fmt(row["mean_solve_time_ms_mean"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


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
            cells += [f"{fmt(r.total)} ± {fmt(r.total_sd)}", f"{int(r.goals)}/{int(r.episodes)}", fmt(r.solve_ms)]
        lines.append(f"| {N} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def late_jumps(j: dict) -> str:
    """The largest jump between consecutive test-set evaluations of the late training curve."""
    mean, worst = j["mean_curve"], j["worst_seed"]
    if j["evaluations"] < 2:
        return f"fewer than two evaluations from step {j['from_step']:,} on"
    if mean["ratio"] is None or worst["ratio"] is None:  # inf in metrics.json is null: a zero total
        return f"from step {j['from_step']:,} on, a total of 0 next to a nonzero one (unbounded ratio)"
    return (f"from step {j['from_step']:,} on, the largest change between consecutive evaluations is "
            f"{fmt(mean['ratio'])}x for the mean over seeds (at step {mean['step']:,}), "
            f"{fmt(worst['ratio'])}x for a single seed (seed {worst['seed']}, step {worst['step']:,})")


def vf_lowers(m: dict) -> str:
    """Sentence: at how many fixed horizons the value function lowers the mean total (paired)."""
    lower, n = m["vf_lowers_fixed_horizons"], m["vf_fixed_horizons"]
    which = f" (N = {', '.join(map(str, lower))})" if lower else ""
    return (f"The VF lowers the mean total (paired, same episodes) at {len(lower)} of {n} fixed horizons{which}"
            f"{', a majority' if 2 * len(lower) > n else ', not a majority'}.")


def per_replicate_goals(m: dict) -> str:
    """``N=5 7/10, 10/10, 10/10; N=10 ...``: goals reached per collection replicate."""
    eps = m["episodes_per_replicate"]
    return "; ".join(f"{p} " + ", ".join(f"{g}/{e}" for g, e in zip(goals, eps[p]))
                     for p, goals in m["goals_per_replicate"].items())


def design_choice_comparisons(cfg: Config, episodes: pd.DataFrame) -> pd.DataFrame:
    """Every variant of the stage ``ablations`` (its episode table) against the default of
    ``params.yaml``, paired (:func:`ahmpc.analysis.intervals.ablation_comparisons`, bootstrap of
    ``statistics``)."""
    st_cfg = cfg.statistics
    return ablation_comparisons(episodes, ablation_defaults(cfg), seed=st_cfg.seed, reps=st_cfg.reps,
                                confidence=st_cfg.confidence)


def design_choices(cfg: Config, episodes: pd.DataFrame, cmp: pd.DataFrame | None = None) -> list[str]:
    """The report's "Design choices" section: per option of the stage ``ablations`` its table and
    every variant against the default, paired (``cmp``, :func:`design_choice_comparisons` if not
    given), with the decision the selection rule gives.

    With a ``replicate`` column (``ablations.replicates`` value functions per configuration, each
    from its own collection seed) the comparisons resample the replicates too."""
    a, st_cfg = cfg.ablations, cfg.statistics
    level = f"{st_cfg.confidence:.0%}"
    with_vf = episodes[episodes.replicate >= 0] if "replicate" in episodes.columns else episodes
    n_rep = int(with_vf.replicate.nunique()) if "replicate" in with_vf.columns else 1
    runs = (f" and, within each pair, the {n_rep} collection replicates of each side" if n_rep > 1 else
            " (one value function per configuration and horizon: the interval does not contain the spread "
            "between collection seeds)")
    out = ["## Design choices of the unicycle MPC", "",
           f"Stage `ablations` (`reports/ablations/collision_avoidance_episodes.csv`): the `{a.episode_set}` "
           "episodes with fixed horizons, one option changed at a time from the defaults of `params.yaml`; "
           f"every value function learned from {a.steps:,} closed-loop steps at its horizon "
           f"(`collect_fixed_horizon`{f'; {n_rep} collection replicates each' if n_rep > 1 else ''}). "
           "Cells: mean ± std of the episode total, goals reached, mean solve time per step. "
           "Defaults are chosen on these episodes only, never on the test or evaluation episodes.", "",
           f"Selection rule: a default is replaced only by a variant whose paired gain over it (default's "
           f"minus the variant's total on the same horizon and episode, rliable bootstrap over the "
           f"(horizon, episode) pairs, N = {', '.join(map(str, a.horizons))} x the {a.episode_set} episodes{runs}, "
           f"{level}) has its interval above 0; among several, "
           "the largest gain. Otherwise the default stays (the paper's or the design's choice, docs/design.md). The "
           "solver is scored without value function and chosen on cost and solve time together "
           "(docs/performance.md).", ""]
    defaults = ablation_defaults(cfg)
    abl = ablation_stats(episodes)
    cmp = design_choice_comparisons(cfg, episodes) if cmp is None else cmp
    for ablation in dict.fromkeys(abl.ablation):
        title, key = ABLATION_TITLES.get(ablation, (ablation, ablation))
        st = abl[abl.ablation == ablation]
        # every variant at every horizon it shares with the others: the mean of its per-horizon means
        common = set.intersection(*(set(g.N_fixed) for _, g in st.groupby("variant")))
        means = st[st.N_fixed.isin(common)].groupby("variant", sort=False).total.mean()
        best = str(means.idxmin()) if len(means) else "–"
        out += [f"**{title}** (`{key}`; this study uses `{defaults.get(ablation, '?')}`; lowest mean total over "
                f"the horizons: `{best}`):", "", ablation_table(abl, ablation), ""]
        rows = cmp[cmp.ablation == ablation]
        for r in rows.itertuples():
            out.append(f"- `{r.variant}` against `{r.default}`: gain {fmt(r.gain)} [{fmt(r.gain_lo)}, "
                       f"{fmt(r.gain_hi)}] per episode over {r.pairs} pairs ({fmt(r.default_mean)} -> "
                       f"{fmt(r.variant_mean)}): {r.verdict}"
                       + (f"; whole replicates resampled{' (replicate r of both sides together)' if r.paired_replicates else ''}"
                          f" [{fmt(r.gain_whole_lo)}, {fmt(r.gain_whole_hi)}], "
                          f"{r.verdict_whole_runs}." if max(r.variant_replicates, r.default_replicates) > 1 else "."))
        better = rows[rows.verdict == "better"]
        if ablation in ABLATIONS_WITHOUT_VALUE_FUNCTION:  # not by the rule: cost and solve time together
            out.append("")
            continue
        if better.empty:
            out.append(f"- Decision by the rule: keep `{defaults.get(ablation)}` (no variant cheaper at {level}).")
        else:
            pick = better.sort_values("gain", ascending=False).iloc[0]
            out.append(f"- Decision by the rule: `{pick.variant}` (gain {fmt(pick.gain)} [{fmt(pick.gain_lo)}, "
                       f"{fmt(pick.gain_hi)}]); **`params.yaml` uses `{pick.default}`**: the study does not "
                       "follow its rule here.")
        out.append("")
    return out


def _rl_beats(s: str, m: dict, st: pd.DataFrame) -> str:
    totals = policy_totals(st, True).drop(ORACLE, errors="ignore")
    rank = list(totals.sort_values().index).index(RL) + 1 if RL in totals.index else None
    verdict = "yes" if m["rl_beats_all_fixed"] else "no"
    return f"{verdict} (RL rank {rank} of {len(totals)}, {fmt(m['rl_cost_mean'])} vs best fixed " \
           f"N={m['best_fixed_horizon']} {fmt(m['best_fixed_cost'])})"


def _rl_gain(s: str, m: dict, st: pd.DataFrame) -> str:
    return (f"{pct(m['rl_improvement_pct'])} over the best fixed N={m['best_fixed_horizon']}, "
            f"{pct(m['rl_improvement_over_second_pct'])} over the second-best fixed "
            f"N={m['second_best_fixed_horizon']}")


def _vf_peak(s: str, m: dict, st: pd.DataFrame) -> str:
    vf = {k: v for k, v in m["vf_improvement_pct"].items() if k != RL and v is not None and math.isfinite(v)}
    if not vf:
        return "–"
    peak = max(vf, key=vf.get)
    jump = abrupt_change(policy_totals(st, False))
    where = f"; sharpest change of the cost without VF between N={jump[0]} and N={jump[1]} " \
            f"({fmt(jump[2])})" if jump else ""
    safe = [p for p in policy_order(st.xs(False, level="vf").index)
            if horizon_of(p) is not None and int(st.loc[(p, False), "violations"]) == 0]
    safe_txt = f"; shortest horizon without violations (no VF): {safe[0]}" if safe else \
        "; every fixed horizon violates without VF"
    return f"largest at N={peak} ({pct(vf[peak])}){where}{safe_txt}"


def _short_long(s: str, m: dict, st: pd.DataFrame) -> str:
    shorts, longs = short_long_split([int(k) for k in m["fixed_costs"]])
    if not longs:
        return "–"
    return (f"N≤{max(shorts)}: {pct(m['vf_improvement_short_mean_pct'])} vs N≥{min(longs)}: "
            f"{pct(m['vf_improvement_long_mean_pct'])} (mean VF improvement)")


def _rl_vf(s: str, m: dict, st: pd.DataFrame) -> str:
    totals = policy_totals(st, False).drop(ORACLE, errors="ignore")
    rank = list(totals.sort_values().index).index(RL) + 1 if RL in totals.index else None
    return f"VF improvement of RL {pct(m['vf_improvement_pct'].get(RL))}; RL without VF ranks {rank} of " \
           f"{len(totals)} policies without VF"


def _converged(s: str, m: dict, st: pd.DataFrame) -> str:
    c = m["convergence_steps"]
    return ("not converged (last evaluations differ by more than "
            f"{100 * m['convergence_tolerance']:.0f} %)") if c is None else f"{c:,} steps"


def _unicycle_findings(m: dict, st: pd.DataFrame) -> list[tuple[str, str, str]]:
    """The two findings about collision avoidance alone: its best fixed horizon, N=5 stuck."""
    cells = []
    for vf in (True, False):
        key = ("N=5", vf)
        if key in st.index:
            r = st.loc[key]
            n = int(r["episodes"])
            cells.append(f"{'with' if vf else 'without'} VF: goal {int(r['goals'])}/{n}, stuck (time-out) "
                         f"{int(r['timeouts'])}/{n}, collisions {int(r['violations'])}/{n}")
    return [("Best fixed horizon for collision avoidance", "N=10",
             f"N={m['best_fixed_horizon']} (cost {fmt(m['best_fixed_cost'])}; second N="
             f"{m['second_best_fixed_horizon']}, {fmt(m['second_best_fixed_cost'])})"),
            ("N=5 gets stuck in front of large obstacles (collision avoidance); the value function "
             "mitigates it", "stays still in front of obstacles, VF helps somewhat",
             "; ".join(cells) if cells else "N=5 not evaluated")]


def findings(metrics: dict[str, dict], stats: dict[str, pd.DataFrame]) -> list[tuple[str, str, str]]:
    """(paper finding, paper, ours) for every paper finding of docs/design.md section 5; 'ours' from the data."""
    names = [s for s in SYSTEMS if s in metrics]

    def per_system(fn) -> str:
        return "; ".join(f"{SYSTEM_TITLES[s]}: {fn(s, metrics[s], stats[s])}" for s in names)

    rows = [("RL beats every fixed horizon (with value function)", "yes, both systems", per_system(_rl_beats)),
            ("RL improvement over the second-best policy (= the best fixed horizon when RL wins)",
             "about 4 % (cart-pendulum), 8 % (collision avoidance)", per_system(_rl_gain))]
    if "collision_avoidance" in metrics:
        rows += _unicycle_findings(metrics["collision_avoidance"], stats["collision_avoidance"])
    rows += [("The value function helps most near the horizon where performance changes abruptly",
              "cart-pendulum: horizons near the minimum that stabilises; collision avoidance: the shortest",
              per_system(_vf_peak)),
             ("Long horizons benefit least from the value function", "yes, both systems", per_system(_short_long)),
             ("RL benefits little from the value function, and is the best policy even without it",
              "yes", per_system(_rl_vf)),
             ("RL converges within about 15k steps", "about 15k steps, both systems", per_system(_converged)),
             ("(not in the paper) the late training curve is smooth", "–",
              per_system(lambda s, m, st: late_jumps(m["curve_late_jumps"])))]
    return rows


VERDICT = {"better": "confirmed", "worse": "contradicted", "not distinguishable": "not distinguishable"}


def interval(lo: float, hi: float) -> str:
    return f"[{fmt(lo)}, {fmt(hi)}]"


def interval_table(pr: Any) -> str:
    """Per policy of a :class:`ahmpc.analysis.metrics.Protocol`: runs, mean and IQM of the episode
    total with their intervals; the oracle and the baselines included, the best fixed horizon marked."""
    lines = ["| policy | VF | runs | episodes | mean total [CI] | IQM [CI] |", "|---|---|---:|---:|---:|---:|"]
    rows = pr.table.assign(name=pr.table.policy.str.rsplit("/", n=1).str[0],
                           vf=pr.table.policy.str.endswith("/vf")).set_index(["name", "vf"])
    for vf in (True, False):
        for name in policy_order(rows.xs(vf, level="vf").index) if vf in rows.index.get_level_values("vf") else []:
            r = rows.loc[(name, vf)]
            label = f"**{name}** (best on validation)" if name == f"N={pr.best_N}" and vf else name
            lines.append(f"| {label} | {'yes' if vf else 'no'} | {int(r.runs)} | {int(r.episodes)} | "
                         f"{fmt(r['mean'])} {interval(r.mean_lo, r.mean_hi)} | {fmt(r['iqm'])} {interval(r.iqm_lo, r.iqm_hi)} |")
    return "\n".join(lines)


def whole_runs(c: Any) -> str:
    """A paired comparison's gain interval with whole runs resampled, and its verdict."""
    return f"whole runs resampled {interval(*c.gain_ci_whole_runs)}, {VERDICT[c.verdict_whole_runs]}"


def verdict_rows(protocols: dict[str, Any]) -> list[tuple[str, str, str, str, str]]:
    """(paper finding, paper, system, verdict, ours with interval) at the protocol's confidence."""
    rows = []
    for system, pr in protocols.items():
        c = pr.rl
        rows.append(("RL beats the best fixed horizon (with value function)", "yes (about 4 % / 8 %)",
                     SYSTEM_TITLES[system], VERDICT[c.verdict],
                     f"gain {fmt(c.gain)} {interval(*c.gain_ci)} ({pct(100 * c.relative_gain)}) over N={pr.best_N}; "
                     f"{whole_runs(c)}; "
                     f"P(RL cheaper) {fmt(c.probability_of_improvement)} {interval(*c.probability_of_improvement_ci)}"))
        for name in (ITERATIVE_DEEPENING, SUPERVISED, BEST_VF_PAIR, ROLLOUT):
            c = pr.baselines_vs_best[name]
            what = f"{name} (privileged: it simulates the plant)" if name == ROLLOUT else name
            rows.append((f"(not in the paper) {what} beats the best fixed horizon", "–", SYSTEM_TITLES[system],
                         VERDICT[c.verdict], f"gain {fmt(c.gain)} {interval(*c.gain_ci)}; {whole_runs(c)}"))
        for name, c in pr.rl_vs.items():
            rows.append((f"(not in the paper) RL beats {name}", "–", SYSTEM_TITLES[system], VERDICT[c.verdict],
                         f"gain {fmt(c.gain)} {interval(*c.gain_ci)}; {whole_runs(c)}"))
        def counts(verdicts: dict[str, str]) -> str:
            return ", ".join(f"{v}: {', '.join(p for p, w in verdicts.items() if w == v)}"
                             for v in VERDICT.values() if v in verdicts.values())

        helps = {p: VERDICT[c.verdict] for p, c in pr.vf_effect.items()}
        whole = {p: VERDICT[c.verdict_whole_runs] for p, c in pr.vf_effect.items()}
        changed = [p for p in helps if helps[p] != whole[p]]
        text = counts(helps) or "–"
        if helps:
            text += ("; whole runs resampled: the same" if not changed else
                     f"; whole runs resampled: {counts(whole)} (changed: {', '.join(changed)})")
        rows.append(("The value function lowers the cost (per policy)", "yes, most at short horizons",
                     SYSTEM_TITLES[system], "per policy", text))
    return rows


def protocol_section(protocols: dict[str, Any], confidence: float, missing: dict[str, str] | None = None) -> list[str]:
    """The study's own answer: verdicts, per-policy intervals, the oracle's headroom and the gap RL
    closes; ``missing``: per system why it could not be computed (said on the page)."""
    notes = [f"- {SYSTEM_TITLES[s]}: not computed, {why}." for s, why in (missing or {}).items()]
    if not protocols:
        return ["## The answer with intervals (evaluation set)", "", *notes, ""] if notes else []
    level = f"{100 * confidence:.0f} %"
    out = ["## The answer with intervals (evaluation set)", "",
           f"Every number of this section is measured on the **evaluation** set; the best fixed horizon is "
           f"chosen on the **validation** set (docs/protocol.md). Intervals: {level} stratified-bootstrap "
           "percentile intervals over (replicate or seed) x episode (rliable; `statistics` in params.yaml); "
           "a comparison against the best fixed horizon is paired by episode. Verdict at "
           f"{level}: *confirmed* when the gain's interval lies above 0, *contradicted* below 0, "
           "*not distinguishable* when it contains 0. The verdict column uses rliable's draws of runs "
           "per episode; *whole runs resampled* is the same gain's interval when each resample draws "
           "whole seeds or replicates, shared by every episode, so that one seed that is dearer in "
           "every episode widens it (a sensitivity check with 3 to 5 runs, not the verdict).", "",
           "| paper finding | paper | system | verdict | ours (evaluation set) |", "|---|---|---|---|---|"]
    out += [f"| {a} | {b} | {c} | {d} | {e} |" for a, b, c, d, e in verdict_rows(protocols)]
    out += ["", *notes, ""] if notes else [""]
    for system, pr in protocols.items():
        g = pr.gap
        gap = ("no headroom: the best fixed horizon is the oracle in every episode" if not math.isfinite(g.share)
               else f"RL closes **{pct(100 * g.share)}** {interval(100 * g.ci[0], 100 * g.ci[1])} (in %) of it")
        best_cost = float(pr.scores[f"N={pr.best_N}/vf"].mean())
        rl_more = -float(pr.rl.gain)
        out += [f"### {SYSTEM_TITLES[system]} (evaluation set, {pr.rl.episode_gain.size} episodes)", "",
                f"Headroom: the per-episode oracle (in each episode the fixed horizon cheapest in hindsight, with "
                f"value function) costs {fmt(g.headroom)} less than the best fixed horizon N={pr.best_N} "
                f"({fmt(100 * g.headroom / best_cost)} % of its {fmt(best_cost)}); {gap}, "
                f"RL costing {fmt(abs(rl_more))} {'more' if rl_more > 0 else 'less'} than N={pr.best_N}."
                + rollout_sentence(pr), "",
                "Mean validation total of each fixed horizon with value function (the choice of the best): "
                + ", ".join(f"N={N} {fmt(v)}" for N, v in pr.validation_means.items()) + ".", "",
                interval_table(pr), "",
                f"![Performance profiles, {SYSTEM_TITLES[system]}, evaluation set](figures/performance_profile_{system}.png)",
                ""]
    return out


def learner_section(metrics: dict[str, dict], protocols: dict[str, Any]) -> list[str]:
    """The learner's diagnostics per system (evaluation set): RL's kept checkpoint against its own
    step-0 policy, the share of the rollout headroom it captures, the distribution of its chosen
    horizons and their Spearman correlation with the state (``metrics.json``: ``rl``)."""
    out: list[str] = []
    for system, pr in protocols.items():
        rl = metrics.get(system, {}).get("rl")
        if rl is None:
            continue
        if not out:
            out = ["## The learner (evaluation set)", "",
                   "RL's kept checkpoint against its own step-0 checkpoint (the untrained actor, with the value "
                   "function of that moment), paired by episode and seed; the share of the rollout bound's headroom "
                   "over N* it captures; the horizons it chose and how they follow the state (Spearman's rho per "
                   "seed over its evaluation steps).", ""]
        c, g = pr.rl_vs_step0, pr.rollout_gap
        out += [f"### {SYSTEM_TITLES[system]}", "",
                f"- Checkpoint chosen on: **{rl.get('checkpoint_set')}**; kept step per seed: "
                + ", ".join(f"seed {k}: {v}" for k, v in rl.get("chosen_steps", {}).items()) + "."]
        if c is not None:
            out.append(f"- RL against its step-0 policy: gain {fmt(c.gain)} {interval(*c.gain_ci)}, "
                       f"{whole_runs(c)}.")
        if g is not None and math.isfinite(g.share):
            out.append(f"- Share of the rollout headroom RL captures: {pct(100 * g.share)} "
                       f"{interval(100 * g.ci[0], 100 * g.ci[1])} (in %).")
        lb = rl.get("loss_breakdown")
        if lb is not None:
            g, v, w = lb["mean_gain"], lb["violation_share"], lb["worst"]
            out.append(f"- Where RL's cost differs from N* = {lb['N_star']}'s (mean gain per episode, N* minus RL, "
                       f"over {lb['episodes']} episodes): total {fmt(g['total'])} = performance {fmt(g['performance'])} "
                       f"+ computation {fmt(g['computation'])} + constraint {fmt(g['constraint'])}; episodes with a "
                       f"violation: RL {share(v['RL'])}, N* {share(v['N_star'])}"
                       + (f"; the worst {w['episodes']} episodes ({100 * w['fraction']:.0f} %) carry "
                          f"{100 * w['share_of_loss']:.0f} % of RL's loss." if w["share_of_loss"] is not None else "."))
        dist = rl.get("horizon_distribution")
        if dist:
            out += ["", f"Chosen horizons (N* = {rl['N_star']}):", "",
                    "| seed | steps | mean | 5 % | 25 % | median | 75 % | 95 % | below N* | at N* | above N* |",
                    "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
            out += [f"| {r['seed']} | {r['steps']} | {fmt(r['mean'])} | {fmt(r['q05'])} | {fmt(r['q25'])} | "
                    f"{fmt(r['q50'])} | {fmt(r['q75'])} | {fmt(r['q95'])} | {share(r['share_below_N_star'])} | "
                    f"{share(r['share_at_N_star'])} | {share(r['share_above_N_star'])} |" for r in dist]
        rho = rl.get("horizon_state_spearman")
        if rho:
            out += ["", "Spearman's rho between the chosen N and the state:", "",
                    "| feature | mean over seeds | smallest | largest |", "|---|---:|---:|---:|"]
            out += [f"| {r['feature']} | {fmt(r['mean_rho'])} | {fmt(r['min_rho'])} | {fmt(r['max_rho'])} |"
                    for r in rho]
        out.append("")
    return out


def learner_ablations_section(metrics: dict[str, dict], confidence: float) -> list[str]:
    """The learner's options by the selection rule (``metrics.json``: ``learner_ablations``): per
    system every variant's validation mean with its interval, its paired gain over the default, and
    the recipe the rule picks."""
    out: list[str] = []
    level = f"{100 * confidence:.0f} %"
    for system, m in metrics.items():
        la = m.get("learner_ablations")
        if la is None:
            continue
        if not out:
            out = ["## Learner options (validation set)", "",
                   f"Stage `learner_ablations`: each option varied alone from the defaults, one SAC run per "
                   f"screening seed, scored by the kept checkpoint's `{la['episode_set']}` episodes (the set the "
                   f"checkpoint is chosen on). Means with {level} intervals (runs: seeds); a variant replaces the "
                   f"default only if its paired gain (by seed and episode) has its {level} interval above 0.", ""]
        gains = {(r["ablation"], str(r["variant"])): r for r in la["comparisons"]}
        out += [f"### {SYSTEM_TITLES[system]} (seeds {la['seeds']})", "",
                "| option | variant | mean total [CI] | gain over the default [CI] | verdict |", "|---|---|---:|---:|---|"]
        for r in la["means"]:
            g = gains.get((r["ablation"], str(r["variant"])))
            title = ABLATION_TITLES.get(r["ablation"], (r["ablation"], ""))[0]
            default = str(r["variant"]) == str(la["defaults"].get(r["ablation"]))
            cell = "default" if default else ("–" if g is None else f"{fmt(g['gain'])} {interval(g['gain_lo'], g['gain_hi'])}")
            out.append(f"| {title} | `{r['variant']}` | {fmt(r['mean'])} {interval(r['mean_lo'], r['mean_hi'])} | "
                       f"{cell} | {'' if g is None else g['verdict']} |")
        changed = {k: v for k, v in la["recipe"].items() if str(v) != str(la["defaults"].get(k))}
        out += ["", "Recipe by the rule: " + (", ".join(f"`{ABLATION_TITLES[k][1]}: {v}`" for k, v in changed.items())
                                              if changed else "the defaults (no variant's gain is above 0 at "
                                              f"{level})") + "."
                + (f" Each was screened alone against the defaults; these {len(changed)} run together in the "
                   "trained policy without a screen of the combination." if len(changed) > 1 else ""), ""]
    return out


def rollout_sentence(pr: Any) -> str:
    """The rollout bound's headroom over ``N*`` and the share of it RL closes (empty without records)."""
    c, g = pr.baselines_vs_best.get(ROLLOUT), pr.rollout_gap
    if c is None:
        return ""
    share = ("" if g is None or not math.isfinite(g.share)
             else f"; RL closes {pct(100 * g.share)} {interval(100 * g.ci[0], 100 * g.ci[1])} (in %) of it")
    return (f" Per-step headroom: rollout policy improvement over N={pr.best_N} (privileged: it simulates the "
            f"plant) gains {fmt(c.gain)} {interval(*c.gain_ci)}{share}.")


def vf_matrix_section(root: Path) -> list[str]:
    """Per system the mean validation total of every fixed horizon with every collection horizon's
    value function (stage ``evaluate_headroom``) and the pair chosen from it."""
    rec, out = Records(root), []
    for system in SYSTEMS:
        path, choice = rec.headroom_matrix(system), rec.headroom_choice(system)
        if not (path.is_file() and choice.is_file()):
            continue
        m = pd.read_csv(path).pivot(index="N", columns="vf_N", values="validation_mean_total")
        best = json.loads(choice.read_text())["best_vf_pair"]
        out += [f"### {SYSTEM_TITLES[system]}: terminal cost against horizon (validation set)", "",
                f"Mean validation total of fixed horizon N (rows) with the value function collected at N' "
                f"(columns), over replicates and episodes; the diagonal is each horizon with its own. Chosen: "
                f"**N={best['N']} with the value function of N'={best['vf_N']}** (`{path.relative_to(rec.root)}`).", "",
                "| N | " + " | ".join(f"N'={c}" for c in m.columns) + " |",
                "|---:|" + "---:|" * len(m.columns)]
        out += [f"| {N} | " + " | ".join(("**" + fmt(v) + "**") if (N, c) == (best["N"], best["vf_N"]) else fmt(v)
                                         for c, v in row.items()) + " |" for N, row in m.iterrows()]
        out.append("")
    return (["## Headroom without learning", ""] + out) if out else []


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "–"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def timings_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "_No stage timings found in `reports/timings/`._"
    lines = ["| stage | wall time (s) | h:mm:ss | floor (s) | wall / floor |", "|---|---:|---:|---:|---:|"]
    for r in rows:
        floor, ratio = r.get("floor_s"), r.get("ratio")
        lines.append(f"| {r['stage']} | {r['wall_s']:.1f} | {_hms(r['wall_s'])} | "
                     f"{'–' if floor is None else f'{floor:.1f}'} | {'–' if ratio is None else f'{ratio:.2f}'} |")
    total = sum(r["wall_s"] for r in rows if math.isfinite(r["wall_s"]))
    lines.append(f"| **total** | **{total:.1f}** | **{_hms(total)}** | | |")
    return "\n".join(lines)


def floor_benchmarks(timings: list[dict[str, Any]]) -> list[str]:
    """The MPC benchmark files (relative to ``reports/bench``) the stages' floors were computed
    from (``floor_basis.benchmarks`` of their timing files), most used first; an MPC benchmark is
    a ``mpc*.json`` file, as :mod:`ahmpc.runtime.floor` looks for them."""
    used = Counter(name for r in timings
                   for name in ((r["data"].get("floor_basis") or {}).get("benchmarks") or {}).values()
                   if fnmatch(Path(name).name, "mpc*.json"))
    return [name for name, _ in used.most_common()]


def bench_table(path: Path) -> str | None:
    if not Path(path).is_file():
        return None
    data = json.loads(Path(path).read_text())
    cols = ["system", "mode", "N", "solves", "median_ms", "p90_ms", "iterations_median", "success_rate"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in data.get("rows", []):
        lines.append("| " + " | ".join(fmt(r.get(c)) if isinstance(r.get(c), float) else str(r.get(c, "–"))
                                       for c in cols) + " |")
    return "\n".join(lines)


def render_results(cfg: Config, root: Path, metrics: dict[str, dict], stats: dict[str, pd.DataFrame],
                   protocols: dict[str, Any] | None = None, design: pd.DataFrame | None = None) -> str:
    """The results page; ``design``: the design choices' comparisons if computed already
    (:func:`design_choice_comparisons`)."""
    root = Path(root)
    out = ["# Results", "",
           "_This page is generated by the pipeline stage `report` (`python -m ahmpc.stages.report`) from the "
           "saved evaluation records; do not edit it by hand. Every number below is computed from "
           "`reports/eval/`, `reports/rl/` and `reports/timings/`._", "",
           f"![{FIGURES[MAIN_FIGURE]}](figures/{MAIN_FIGURE}.png)", "",
           *protocol_section(protocols or {}, cfg.statistics.confidence,
                             {s: m["protocol_not_computed"] for s, m in metrics.items() if "protocol_not_computed" in m}),
           *vf_matrix_section(root),
           "## Paper findings against this reproduction (test set)", "",
           "The paper's 10 test episodes, as in the paper (no intervals; the section above has them).", "",
           "| paper finding | paper | ours (test set) |", "|---|---|---|"]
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
                f"Test set (this table): {_n_test_episodes(stats[system])} episodes; computation cost `lambda_N · sum N` with `lambda_N = {lam:g}`. "
                "Cells are mean ± std over episodes; for RL the bracket is the std over seeds of the per-seed "
                "means (the mean is the mean of the seed means); fixed horizons with VF are over their collection "
                "replicates too. *oracle*: per episode the fixed horizon cheapest in hindsight. Counts are over "
                "all episodes (and seeds or replicates).", "",
                policy_table(stats[system], system), "",
                f"- Best fixed horizon (with VF): **N={m['best_fixed_horizon']}**, mean total "
                f"{fmt(m['best_fixed_cost'])}; second best N={m['second_best_fixed_horizon']}, "
                f"{fmt(m['second_best_fixed_cost'])}.",
                f"- RL (with VF): {fmt(m['rl_cost_mean'])} ± {fmt(m['rl_cost_std'])} (std over seeds), mean "
                f"horizon {fmt(m['rl_mean_horizon'])}; improvement over the best fixed horizon "
                f"**{pct(m['rl_improvement_pct'])}**, over the second best {pct(m['rl_improvement_over_second_pct'])}.",
                f"- RL without VF: {fmt(m['rl_cost_mean_novf'])}; VF improvement per policy: "
                + ", ".join(f"{('N=' + k) if k != RL else k} {pct(v)}" for k, v in m["vf_improvement_pct"].items())
                + ".",
                "- " + vf_lowers(m),
                *([f"- Goals per collection replicate (fixed horizons with VF): {per_replicate_goals(m)}."]
                  if "goals_per_replicate" in m else []),
                "- Convergence of training: " + (f"{m['convergence_steps']:,} steps" if m["convergence_steps"] is not None
                                                 else "not converged")
                + f" (final test cost {fmt(m['final_training_cost'])}, mean of the last two evaluations).",
                "- Late training curve: " + late_jumps(m["curve_late_jumps"]) + ".", ""]
    out += learner_section(metrics, protocols or {})
    out += learner_ablations_section(metrics, cfg.statistics.confidence)
    out += design_choices(cfg, load_ablations(root), design)
    timings = load_timings(root)
    out += ["## Wall time of the stages", "", "Measured on this machine (`reports/timings/*.json`); the floor is the "
            "stage's MPC calls and SAC gradient steps at the benchmark's median times over its workers "
            "(`python -m ahmpc.tools.floor`, which also splits the time).", "",
            timings_table(timings), ""]
    for name in floor_benchmarks(timings):
        bench = bench_table(root / BENCH_DIR / name)
        if bench:
            out += [f"## MPC benchmark `{name}`", "", f"From `{BENCH_DIR / name}`, which the stages' floors "
                    "used (`python -m ahmpc.tools.bench`; times per solve).", "", bench, ""]
    out += ["## Figures", ""]
    out += [f"- [{name}](figures/{name}.png) ([pdf](figures/{name}.pdf)): {cap}" for name, cap in FIGURES.items()]
    out.append("")
    return "\n".join(out)


def _n_test_episodes(stats: pd.DataFrame) -> int:
    row = stats.iloc[0]
    return int(row["episodes"] // max(1, int(row.get("runs", row["seeds"]))))
