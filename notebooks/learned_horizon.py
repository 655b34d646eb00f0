# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The learned horizon
#
# What did the SAC horizon policy learn? At every step it picks the MPC's prediction horizon
# $N \in [1, N_\text{max}]$ from the observed state (docs/design.md §4). Here we look at its
# deterministic evaluation on the stored test episodes:
#
# 1. how the chosen $N$ depends on the state (cart-pendulum: pole angle $|\beta|$, angular rate
#    $|\omega|$, steps to the next reference switch; collision avoidance: clearance to the
#    obstacles and distance to the goal),
# 2. the distribution of the chosen $N$ per system and seed,
# 3. a comparison with the fixed horizons on the same episodes: is RL's $N$ shorter or longer than
#    the fixed horizon that did best?
#
# Only pipeline outputs are read: `reports/eval/<system>_{rl,fixed}_steps.parquet`,
# `reports/eval/<system>_{rl,fixed}_episodes.csv` and `params.yaml` (reference period), found from
# the project root (the `ROOT` parameter, else the folder above the working directory holding
# `dvc.yaml`). The Inputs list below says which records are missing and which stage writes them.

# %% tags=["parameters"]
ROOT = None  # project root; None: found from the working directory (the folder holding dvc.yaml)
RL_VF = True  # analyse the RL runs with (True) or without (False) the value function; fixed horizons alike

# %%
# %matplotlib inline
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from IPython.display import Markdown, display

from ahmpc.analysis.notebook import inputs_report, project_root, skip_remaining_cells
from ahmpc.config import SYSTEMS, load_config
from ahmpc.rollout import records

root = project_root(ROOT)
rec = records.Records(root)
TITLES = {"cart_pendulum": "cart-pendulum", "collision_avoidance": "collision avoidance"}
sns.set_theme(style="whitegrid", context="notebook")
plt.rcParams["figure.dpi"] = 90
pd.set_option("display.precision", 3)

cfg = load_config(root / "params.yaml")  # the parameters the records were made with
PERIOD, N_MAX = cfg.cart_pendulum.reference_period, cfg.mpc.horizon_max
print(f"ROOT = {root}\nkernel python = {sys.executable}\nreference period {PERIOD} steps, N_max {N_MAX}")


# %%
needed = [(p, records.WRITER[kind].format(system=system)) for system in SYSTEMS for kind in records.KINDS
          for p in (rec.steps(system, kind), rec.episodes(system, kind))]
text, missing = inputs_report(root, needed)
display(Markdown("**Inputs**\n\n" + text))


def load(kind: str, what: str) -> pd.DataFrame:
    """Records of ``kind`` of every system that has them (``what``: steps | episodes), flags as bool."""
    loader = records.load_steps if what == "steps" else records.load_episodes
    path = rec.steps if what == "steps" else rec.episodes
    frames = [loader(root, s, kinds=[kind]).assign(system=s) for s in SYSTEMS if path(s, kind).is_file()]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["system", "vf"])


rl_all, fx_all = load("rl", "steps"), load("fixed", "steps")
rl_ep_all, fx_ep_all = load("rl", "episodes"), load("fixed", "episodes")
if rl_all.empty:
    skip_remaining_cells(f"skipped: no RL step records under {root} (see Inputs above); "
                         "run `dvc repro evaluate_horizon_policy` first")

# %%
rl = rl_all[rl_all.vf == RL_VF].copy()
# one run per fixed horizon: with the value function, that of collection replicate 0 (replicate -1: without)
fx = fx_all[(fx_all.vf == RL_VF) & (fx_all.replicate <= 0)].copy() if not fx_all.empty else fx_all
fx_ep = fx_ep_all[(fx_ep_all.vf == RL_VF) & (fx_ep_all.replicate <= 0)].copy() if not fx_ep_all.empty else fx_ep_all
rl_ep = rl_ep_all[rl_ep_all.vf == RL_VF].copy() if not rl_ep_all.empty else rl_ep_all

# state features the horizon may depend on (x is the state at which N was chosen)
cp = rl.system == "cart_pendulum"
if cp.any():
    rl.loc[cp, "|beta|"] = rl.loc[cp, "x2"].abs()
    rl.loc[cp, "|omega|"] = rl.loc[cp, "x3"].abs()
    rl.loc[cp, "steps to switch"] = PERIOD - rl.loc[cp, "t"] % PERIOD
    if "reference" in rl:
        rl.loc[cp, "|eta - eta_r|"] = (rl.loc[cp, "x0"] - rl.loc[cp, "reference"]).abs()
FEATURES = {"cart_pendulum": ["|beta|", "|omega|", "steps to switch", "|eta - eta_r|"],
            "collision_avoidance": ["clearance", "goal_distance"]}
FEATURES = {s: [f for f in fs if f in rl and rl.loc[rl.system == s, f].notna().any()] for s, fs in FEATURES.items()}
systems_present = [s for s in SYSTEMS if (rl.system == s).any()]
rl.groupby(["system", "seed"]).agg(episodes=("episode", "nunique"), steps=("t", "size"), mean_N=("N", "mean"))


# %% [markdown]
# ## How the horizon depends on the state
#
# Every RL step is a point (hexagonal bins when there are many); the lines are the mean $N$ in
# quantile bins of the feature, per seed. The table gives Spearman rank correlations of $N$ with
# each feature per seed (positive: longer horizons where the feature is larger).

# %%
def binned_means(x: pd.Series, y: pd.Series, bins: int = 10) -> pd.DataFrame:
    ok = x.notna() & y.notna() & np.isfinite(x)
    x, y = x[ok], y[ok]
    if len(x) < 2 or x.nunique() < 2:
        return pd.DataFrame(columns=["x", "N"])
    q = pd.qcut(x, q=min(bins, x.nunique()), duplicates="drop")
    return pd.DataFrame({"x": x, "N": y, "bin": q}).groupby("bin", observed=True).agg(x=("x", "median"), N=("N", "mean"))


for system in systems_present:
    d = rl[rl.system == system]
    feats = FEATURES[system]
    if not feats:
        continue
    fig, axes = plt.subplots(1, len(feats), figsize=(4.3 * len(feats), 3.6), squeeze=False)
    seeds = sorted(d.seed.unique())
    colors = dict(zip(seeds, sns.color_palette("tab10", len(seeds))))
    for ax, f in zip(axes[0], feats):
        v = d[[f, "N", "seed"]].replace([np.inf, -np.inf], np.nan).dropna()
        if len(v) >= 400:
            ax.hexbin(v[f], v.N, gridsize=25, mincnt=1, cmap="Greys", bins="log")
        else:
            ax.scatter(v[f], v.N + np.random.default_rng(0).uniform(-0.3, 0.3, len(v)), s=8, alpha=0.35, color="0.4")
        for s in seeds:
            b = binned_means(v.loc[v.seed == s, f], v.loc[v.seed == s, "N"])
            if not b.empty:
                ax.plot(b.x, b.N, "o-", color=colors[s], label=f"seed {s}", ms=4)
        ax.set(xlabel=f, ylabel="chosen N", ylim=(0, N_MAX + 1))
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{TITLES[system]}: chosen horizon vs state (RL, vf={RL_VF})")
    fig.tight_layout()
    plt.show()

corr_rows = []
for system in systems_present:
    d = rl[rl.system == system]
    for s, g in d.groupby("seed"):
        for f in FEATURES[system]:
            v = g[[f, "N"]].replace([np.inf, -np.inf], np.nan).dropna()
            rho = v.N.corr(v[f], method="spearman") if len(v) >= 3 and v.N.nunique() > 1 and v[f].nunique() > 1 else np.nan
            corr_rows.append({"system": system, "seed": int(s), "feature": f, "spearman": rho, "n": len(v)})
corr = pd.DataFrame(corr_rows)
corr.set_index(["system", "feature", "seed"]).spearman.unstack("seed") if not corr.empty else corr

# %% [markdown]
# ## Distribution of the chosen horizon
#
# Per system and seed, over all steps of the test episodes, and the mean $N$ along the episode
# (time $t$). The table also gives the share of steps at the bounds $N = 1$ and $N = N_\text{max}$
# and, for comparison, the RL runs without the value function.

# %%
def n_stats(g: pd.DataFrame) -> pd.Series:
    return pd.Series({"steps": len(g), "mean": g.N.mean(), "median": g.N.median(), "std": g.N.std(),
                      "p10": g.N.quantile(0.1), "p90": g.N.quantile(0.9), "at 1": (g.N == 1).mean(),
                      f"at {N_MAX}": (g.N == N_MAX).mean()})


dist = rl_all.groupby(["system", "vf", "seed"])[["N"]].apply(n_stats)
display(dist)
if systems_present:
    fig, axes = plt.subplots(2, len(systems_present), figsize=(6.5 * len(systems_present), 7), squeeze=False)
    for j, system in enumerate(systems_present):
        d = rl[rl.system == system].assign(seed=lambda f: f.seed.astype(str))
        sns.histplot(data=d, x="N", hue="seed", discrete=True, stat="probability", common_norm=False,
                     element="step", fill=False, ax=axes[0, j])
        axes[0, j].set(title=TITLES[system], xlabel="chosen N", xlim=(0, N_MAX + 1))
        m = d.groupby(["seed", "t"], as_index=False).N.mean()
        sns.lineplot(data=m, x="t", y="N", hue="seed", ax=axes[1, j], errorbar=None)
        if system == "cart_pendulum":
            for k in range(PERIOD, int(d.t.max()) + 1, PERIOD):
                axes[1, j].axvline(k, color="tab:green", ls="--", lw=1)
        axes[1, j].set(xlabel="time step t (dashed: reference switch)" if system == "cart_pendulum" else "time step t",
                       ylabel="mean chosen N over episodes", ylim=(0, N_MAX + 1))
    fig.tight_layout()
    plt.show()

# %% [markdown]
# ## Compared with the best fixed horizon
#
# Two references, both on the same test episodes and with the same value-function setting:
#
# * **episode-best fixed horizon**: for each test episode, the fixed horizon whose *episode* had the
#   lowest total cost (ties: the shortest). Every RL step of that episode is compared with it.
# * **step-best fixed horizon (proxy)**: for each test episode and time $t$, the fixed horizon
#   whose *step* cost (`cost_total`: performance + $\lambda_N N$ + constraint) at that $t$ was lowest,
#   among the fixed horizons still running at $t$ (at least two; ties: the shortest). This is only a
#   proxy: after the first steps the fixed-horizon runs are in different states than the RL run,
#   and a greedy per-step cost ignores what a horizon buys later.
#
# RL's $N$ counts as *about equal* when it lies within half the spacing of the fixed-horizon grid
# of the reference, otherwise as *shorter* or *longer*.

# %%
if fx.empty or fx_ep.empty:
    display(Markdown("**The comparison with the fixed horizons is empty**: it needs the fixed-horizon records "
                     "(`reports/eval/<system>_fixed_steps.parquet`, `reports/eval/<system>_fixed_episodes.csv`, "
                     f"with vf={RL_VF}), written by `evaluate_fixed_horizons`; see Inputs above."))
horizons = sorted(int(n) for n in (fx.N_fixed.unique() if not fx.empty else
                                   fx_ep.N_fixed.unique() if not fx_ep.empty else []))
TOL = 0.5 * float(np.min(np.diff(horizons))) if len(horizons) >= 2 else 0.0


def classify(diff: pd.Series) -> pd.Series:
    return pd.Series(np.select([diff < -TOL, diff > TOL], ["shorter", "longer"], "about equal"), index=diff.index)


# episode-best fixed horizon
if not fx_ep.empty:
    e = fx_ep.sort_values(["system", "episode", "total", "N_fixed"])
    ep_best = e.groupby(["system", "episode"], as_index=False).first()[["system", "episode", "N_fixed", "total"]]
    ep_best = ep_best.rename(columns={"N_fixed": "N_ep_best", "total": "total_ep_best"})
else:
    ep_best = pd.DataFrame(columns=["system", "episode", "N_ep_best", "total_ep_best"])

# step-best fixed horizon (proxy)
if not fx.empty:
    alive = fx.groupby(["system", "episode", "t"]).N_fixed.transform("size")
    s = fx[alive >= 2].sort_values(["system", "episode", "t", "cost_total", "N_fixed"])
    step_best = (s.groupby(["system", "episode", "t"], as_index=False).first()
                 [["system", "episode", "t", "N_fixed", "cost_total"]]
                 .rename(columns={"N_fixed": "N_step_best", "cost_total": "cost_step_best"}))
else:
    step_best = pd.DataFrame(columns=["system", "episode", "t", "N_step_best", "cost_step_best"])

cmp = (rl[["system", "seed", "episode", "t", "N", "cost_total"]]
       .merge(ep_best, on=["system", "episode"], how="left")
       .merge(step_best, on=["system", "episode", "t"], how="left"))
cmp["vs episode-best"] = classify(cmp.N - cmp.N_ep_best).where(cmp.N_ep_best.notna())
cmp["vs step-best"] = classify(cmp.N - cmp.N_step_best).where(cmp.N_step_best.notna())

share_rows = []
for ref in ("vs episode-best", "vs step-best"):
    for (system, seed), g in cmp.groupby(["system", "seed"]):
        c = g[ref].dropna()
        ref_col = "N_ep_best" if ref == "vs episode-best" else "N_step_best"
        share_rows.append({"system": system, "seed": int(seed), "reference": ref, "steps compared": len(c),
                           **{k: (c == k).mean() if len(c) else np.nan for k in ("shorter", "about equal", "longer")},
                           "mean N_RL - N_ref": (g.N - g[ref_col]).mean()})
shares = pd.DataFrame(share_rows)
display(shares.set_index(["system", "reference", "seed"]).sort_index() if not shares.empty else shares)
display(ep_best.pivot_table(index="episode", columns="system", values="N_ep_best") if not ep_best.empty else
        Markdown("_no fixed-horizon episodes_"))

# %%
if systems_present and not cmp[["N_ep_best", "N_step_best"]].isna().all().all():
    fig, axes = plt.subplots(1, len(systems_present), figsize=(6.5 * len(systems_present), 3.6), squeeze=False)
    for j, system in enumerate(systems_present):
        c = cmp[cmp.system == system]
        long_ = pd.concat([pd.DataFrame({"N_RL - N_ref": c.N - c.N_ep_best, "reference": "episode-best"}),
                           pd.DataFrame({"N_RL - N_ref": c.N - c.N_step_best, "reference": "step-best (proxy)"})]).dropna()
        if not long_.empty:
            sns.histplot(data=long_, x="N_RL - N_ref", hue="reference", stat="probability", common_norm=False,
                         discrete=True, element="step", ax=axes[0, j])
        axes[0, j].axvline(0, color="k", lw=1)
        axes[0, j].set(title=TITLES[system], xlabel="RL's N minus the reference fixed horizon")
    fig.tight_layout()
    plt.show()

    # one example episode per system: RL's N along t against both references
    fig, axes = plt.subplots(1, len(systems_present), figsize=(6.5 * len(systems_present), 3.6), squeeze=False)
    for j, system in enumerate(systems_present):
        c = cmp[cmp.system == system]
        ep = int(c.episode.min())
        c = c[c.episode == ep]
        for seed, g in c.groupby("seed"):
            axes[0, j].plot(g.t, g.N, "-", lw=1.5, label=f"RL seed {seed}")
        sb = step_best[(step_best.system == system) & (step_best.episode == ep)]
        axes[0, j].plot(sb.t, sb.N_step_best, ".", color="k", ms=4, label="step-best fixed (proxy)")
        eb = ep_best[(ep_best.system == system) & (ep_best.episode == ep)]
        if not eb.empty:
            axes[0, j].axhline(eb.N_ep_best.iloc[0], color="tab:red", ls="--", label="episode-best fixed")
        axes[0, j].set(title=f"{TITLES[system]}, test episode {ep}", xlabel="t", ylabel="N", ylim=(0, N_MAX + 1))
        axes[0, j].legend(fontsize=7)
    fig.tight_layout()
    plt.show()

# %% [markdown]
# Episode costs: RL against the episode-best fixed horizon (an oracle that knows in advance which
# fixed horizon suits the episode).

# %%
if not rl_ep.empty and not ep_best.empty:
    oracle = rl_ep[["system", "seed", "episode", "total", "mean_N"]].merge(ep_best, on=["system", "episode"])
    oracle["RL better"] = oracle.total < oracle.total_ep_best
    oracle_sum = oracle.groupby(["system", "seed"]).agg(
        episodes=("episode", "size"), RL_total=("total", "mean"), best_fixed_total=("total_ep_best", "mean"),
        RL_better_share=("RL better", "mean"), RL_mean_N=("mean_N", "mean"), best_fixed_mean_N=("N_ep_best", "mean"))
    display(oracle_sum)
else:
    oracle = pd.DataFrame()
    print("no episode table to compare")

# %% [markdown]
# ## Summary

# %%
lines = []
for system in systems_present:
    d = rl[rl.system == system]
    per_seed = d.groupby("seed").N.agg(["mean", "median"])
    lines.append(f"**{TITLES[system]}** (RL with vf={RL_VF}, {d.seed.nunique()} seed(s), "
                 f"{d.groupby('seed').episode.nunique().max()} test episodes): mean chosen N "
                 + ", ".join(f"{m:.1f} (seed {s}, median {md:.0f})" for s, m, md in
                             zip(per_seed.index, per_seed["mean"], per_seed["median"]))
                 + f"; {100 * (d.N == N_MAX).mean():.0f} % of steps at N_max and {100 * (d.N == 1).mean():.0f} % at N = 1.")
    c = corr[(corr.system == system)].dropna(subset=["spearman"]) if not corr.empty else corr
    if not c.empty:
        m = c.groupby("feature").spearman.mean()
        top = m.abs().idxmax()
        signs = c[c.feature == top].spearman
        agree = "all seeds agree in sign" if (np.sign(signs) == np.sign(m[top])).all() else "seeds disagree in sign"
        lines.append(f"- Strongest state dependence: {top} (mean Spearman {m[top]:+.2f} over seeds, {agree}); "
                     + ", ".join(f"{f} {v:+.2f}" for f, v in m.items() if f != top) + ".")
    s = shares[shares.system == system] if not shares.empty else shares
    for ref in ("vs episode-best", "vs step-best"):
        r = s[s.reference == ref] if not s.empty else s
        if r.empty or r["steps compared"].sum() == 0:
            continue
        w = r["steps compared"] / r["steps compared"].sum()
        lines.append(f"- {ref} fixed horizon (grid {horizons}, tolerance +-{TOL:g}): RL's N is shorter in "
                     f"{100 * (w * r.shorter).sum():.0f} %, about equal in {100 * (w * r['about equal']).sum():.0f} % "
                     f"and longer in {100 * (w * r.longer).sum():.0f} % of {int(r['steps compared'].sum())} steps "
                     f"(mean difference {(w * r['mean N_RL - N_ref']).sum():+.1f}).")
    if not oracle.empty:
        o = oracle[oracle.system == system]
        if not o.empty:
            lines.append(f"- RL beats the episode-best fixed horizon in {100 * o['RL better'].mean():.0f} % of "
                         f"{len(o)} (seed, episode) pairs; mean total {o.total.mean():.3g} vs {o.total_ep_best.mean():.3g}.")
    lines.append("")
display(Markdown("\n".join(lines) if lines else "_no RL step records_"))
