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
# # Value-function ablation
#
# Does the learned terminal cost (the quadratic value function, docs/design.md §3) make the MPC
# better, and where? Every policy of the evaluation -- each fixed horizon with its own value
# function and the RL horizon policy of each seed with its jointly learned one -- was run on the
# **same stored test episodes** once with and once without the value function ("without" means
# no terminal cost). So the comparison is *paired*: for every policy and test episode
#
# $$\Delta = J_\text{total}(\text{without V}) - J_\text{total}(\text{with V}),$$
#
# positive when the value function helps. We report the mean of $\Delta$ over the test
# episodes (and a fixed horizon's collection replicates), the same as a percentage of the cost
# without the value function, and 95 % confidence intervals of rliable's stratified bootstrap,
# paired by episode (`ahmpc.analysis.intervals.paired_comparison`, the `statistics` seed and
# resamples of params.yaml; the report uses the same call on the evaluation set). The paper (Fig. 2) finds the
# value function helps most near the horizon where performance changes abruptly and least for
# long horizons.
#
# This notebook only reads pipeline outputs (`reports/eval/*_episodes.csv`,
# `reports/eval/<system>_*_steps.parquet`, `models/<system>/{fixed,rl}/*/value_function.json`), found
# from the project root (the `ROOT` parameter, else the folder above the working directory holding
# `dvc.yaml`). The Inputs list below says which are missing and which stage writes them.

# %% tags=["parameters"]
ROOT = None  # project root; None: found from the working directory (the folder holding dvc.yaml)

# %%
# %matplotlib inline
import contextlib
import io
import json
import os
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from IPython.display import Markdown, display

from ahmpc.analysis import intervals
from ahmpc.analysis.notebook import inputs_report, project_root, skip_remaining_cells
from ahmpc.config import SYSTEMS, load_config
from ahmpc.rollout import records
from ahmpc.runtime.pool import run_pool
from ahmpc.value_function import QuadraticValueFunction

root = project_root(ROOT)
rec = records.Records(root)
TITLES = {"cart_pendulum": "cart-pendulum", "collision_avoidance": "collision avoidance"}
STATS = load_config(root / "params.yaml").statistics  # seed, resamples and level of every interval
N_BOOT = STATS.reps
sns.set_theme(style="whitegrid", context="notebook")
plt.rcParams["figure.dpi"] = 90
pd.set_option("display.precision", 3)
print(f"ROOT = {root}\nkernel python = {sys.executable}")


# %%
def read_csv(path: Path) -> pd.DataFrame:
    return pd.read_csv(path) if path.is_file() else pd.DataFrame()


def read_parquet(path: Path) -> pd.DataFrame:
    return pd.read_parquet(path) if path.is_file() else pd.DataFrame()


def label(row) -> str:
    """Policy label: 'N=10' for a fixed horizon, 'RL s0' for the RL policy of seed 0."""
    return f"RL s{int(row.seed)}" if row.kind == "rl" else f"N={int(row.N_fixed)}"


def maybe_symlog(ax, values, axis: str = "y") -> None:
    """Switch an axis to symlog when a few values are > 100x the typical small one (they would flatten the rest).

    Linear range: lower quartile (few values: minimum) of the non-zero |values|, at least 1e-3 of the largest.
    """
    a = np.abs(np.asarray(values, dtype=float).ravel())
    a = a[np.isfinite(a) & (a > 0)]
    if not a.size:
        return
    low = float(np.quantile(a, 0.25)) if a.size >= 8 else float(a.min())
    scale = max(low, 1e-3 * float(a.max()))
    if a.max() > 100 * scale:
        (ax.set_yscale if axis == "y" else ax.set_xscale)("symlog", linthresh=scale)
        ax.relim()
        ax.autoscale_view()


needed = [(p, records.WRITER[kind].format(system=system)) for system in SYSTEMS for kind in records.KINDS
          for p in (rec.episodes(system, kind), rec.steps(system, kind))]
needed += [(rec.model_fixed_dir(system), f"collect_fixed_horizon@{system}") for system in SYSTEMS]
needed += [(rec.model_rl_dir(system), "train_horizon_policy") for system in SYSTEMS]
text, missing = inputs_report(root, needed)
display(Markdown("**Inputs**\n\n" + text))

episodes = [records.load_episodes(root, s, kinds=[k]).assign(system=s) for s in SYSTEMS for k in records.KINDS
            if rec.episodes(s, k).is_file()]
steps = [records.load_steps(root, s, kinds=[k]).assign(system=s) for s in SYSTEMS for k in records.KINDS
         if rec.steps(s, k).is_file()]
episodes = pd.concat(episodes, ignore_index=True) if episodes else pd.DataFrame()
steps = pd.concat(steps, ignore_index=True) if steps else pd.DataFrame()
if episodes.empty:
    skip_remaining_cells(f"skipped: no evaluation records under {root}/reports/eval (see Inputs above); "
                         "run `dvc repro evaluate_fixed_horizons evaluate_horizon_policy` first")
else:
    episodes["label"] = episodes.apply(label, axis=1)
    display(episodes.groupby(["system", "kind", "vf"]).agg(policies=("label", "nunique"),
                                                            episodes=("episode", "nunique")))

# %% [markdown]
# ## Paired differences
#
# One row per (system, policy, seed, test episode) with the cost without and with the value
# function. Only episodes present in both runs are paired. For the RL policy we also pool the
# seeds ("RL all"): the per-episode difference averaged over seeds, so the bootstrap still
# resamples test episodes.

# %%
KEYS = ["system", "kind", "label", "N_fixed", "seed", "episode"]
COLS = ["total", "performance", "computation", "constraint", "violation", "goal_reached", "steps", "mean_N"]
# a fixed horizon's value functions come from several collection replicates: each pairs with the
# one run without value function (column `replicate` of the vf side)
paired = (episodes[~episodes.vf][KEYS + COLS]
          .merge(episodes[episodes.vf][KEYS + ["replicate"] + COLS], on=KEYS, suffixes=("_novf", "_vf"))
          .dropna(subset=["total_vf", "total_novf"]).reset_index(drop=True))
paired["diff"] = paired.total_novf - paired.total_vf
for c in ("performance", "computation", "constraint"):
    paired[f"diff_{c}"] = paired[f"{c}_novf"] - paired[f"{c}_vf"]

rl_all = (paired[paired.kind == "rl"].groupby(["system", "episode"], as_index=False)
          [["total_novf", "total_vf", "diff", "diff_performance", "diff_computation", "diff_constraint"]].mean()
          .assign(kind="rl_all", label="RL all", N_fixed=-1, seed=-1))


def order(labels) -> list[str]:
    """Fixed horizons by N, then RL seeds, then the pooled RL."""
    def key(s):
        if s.startswith("N="):
            return (0, int(s[2:]))
        return (1, int(s[4:])) if s.startswith("RL s") else (2, 0)
    return sorted(set(labels), key=key)


print(f"{len(paired)} paired episodes")
paired[KEYS + ["total_novf", "total_vf", "diff", "violation_novf", "violation_vf"]].head(8)

# %%
def run_matrices(g: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """A policy's run x episode totals with and without the value function: runs are a fixed
    horizon's collection replicates (each paired with the one run without value function) or RL's seeds."""
    run = "replicate" if (g.kind == "fixed").all() else "seed"
    vf = g.pivot_table(index=run, columns="episode", values="total_vf").to_numpy(float)
    novf = g.drop_duplicates([run if run == "seed" else "seed", "episode"]).pivot_table(
        index=run if run == "seed" else "seed", columns="episode", values="total_novf").to_numpy(float)
    return vf, novf


def summary(vf: np.ndarray, novf: np.ndarray, c) -> dict:
    """Mean paired difference (without minus with the value function) and its percent of the no-vf
    cost, with the paired stratified-bootstrap CIs of ``c`` (rliable, `intervals.paired_comparison`:
    runs resampled within the resampled episodes); ``c`` is None with fewer than 2 episodes."""
    out = {"n": vf.shape[1], "runs": vf.shape[0], "mean_novf": novf.mean(), "mean_vf": vf.mean()}
    if c is None:
        return {**out, "mean_diff": novf.mean() - vf.mean(), "lo": np.nan, "hi": np.nan, "pct": np.nan,
                "pct_lo": np.nan, "pct_hi": np.nan, "share_better": np.nan}
    return {**out, "mean_diff": c.gain, "lo": c.gain_ci[0], "hi": c.gain_ci[1], "pct": 100 * c.relative_gain,
            "pct_lo": 100 * c.relative_gain_ci[0], "pct_hi": 100 * c.relative_gain_ci[1],
            "share_better": float(np.mean(c.episode_gain > 0)), "p_improvement": c.probability_of_improvement}


groups = list(pd.concat([paired, rl_all], ignore_index=True).groupby(["system", "label"], sort=False))
mats = [run_matrices(g) for _, g in groups]
# in worker processes, one per core (the pool's lines of progress not shown); every comparison
# seeds its own bootstrap, so side by side they give what one after the other would
jobs = [(vf, novf, STATS.seed, STATS.reps, STATS.confidence) for vf, novf in mats if vf.shape[1] >= 2]
with contextlib.redirect_stdout(io.StringIO()):
    boot = run_pool(intervals.paired_comparison, jobs, os.cpu_count() or 1, "paired comparisons")
rows = []
for ((system, lab), g), (vf, novf) in zip(groups, mats):
    c = boot.pop(0) if vf.shape[1] >= 2 else None
    rows.append({"system": system, "label": lab, "kind": g.kind.iloc[0], "N_fixed": int(g.N_fixed.iloc[0]),
                 **summary(vf, novf, c)})
ablation = pd.DataFrame(rows)
if not ablation.empty:
    ablation["label"] = pd.Categorical(ablation.label, order(ablation.label))
    ablation = ablation.sort_values(["system", "label"]).reset_index(drop=True)
    ablation["ci_excludes_0"] = (ablation.lo > 0) | (ablation.hi < 0)
ablation

# %% [markdown]
# The figure shows every paired episode (dots) and the mean difference with its bootstrap 95 %
# interval (black) per policy; above zero the value function lowered the total cost. The lower
# row is the same relative to the mean cost without the value function. (Here and below, when a
# few values are more than 100 times the typical small one, the axis switches to symlog.)

# %%
systems_present = [s for s in SYSTEMS if s in set(paired.system)]
if systems_present:
    fig, axes = plt.subplots(2, len(systems_present), figsize=(6.5 * len(systems_present), 7.5), squeeze=False)
    for j, system in enumerate(systems_present):
        pts = pd.concat([paired[paired.system == system], rl_all[rl_all.system == system]], ignore_index=True)
        labs = order(pts.label)
        ab = ablation[ablation.system == system].set_index("label").reindex(labs)
        x = np.arange(len(labs))
        ax = axes[0, j]
        np.random.seed(STATS.seed)  # seaborn's jitter draws from numpy's global generator
        sns.stripplot(data=pts, x="label", y="diff", order=labs, hue="kind", ax=ax, alpha=0.55, jitter=0.2,
                      size=4, legend=j == 0)
        ax.errorbar(x, ab.mean_diff, yerr=[ab.mean_diff - ab.lo, ab.hi - ab.mean_diff], fmt="o", color="k",
                    capsize=4, ms=6, label="mean, 95 % CI")
        ax.axhline(0, color="0.3", lw=1)
        maybe_symlog(ax, pts["diff"])
        ax.set(title=TITLES[system], xlabel="", ylabel="total cost: without V - with V")
        if j == 0:
            ax.legend(loc="best", fontsize=8)
        ax = axes[1, j]
        ax.errorbar(x, ab.pct, yerr=[ab.pct - ab.pct_lo, ab.pct_hi - ab.pct], fmt="o", color="tab:purple", capsize=4)
        ax.axhline(0, color="0.3", lw=1)
        maybe_symlog(ax, ab[["pct", "pct_lo", "pct_hi"]].to_numpy(float))
        ax.set_xticks(x, labs)
        ax.set(xlabel="policy", ylabel="improvement, % of cost without V")
        for a in axes[:, j]:
            a.tick_params(axis="x", rotation=45)
    fig.tight_layout()
    plt.show()
else:
    print("no paired episodes to plot")

# %% [markdown]
# Which part of the cost moves? The total is performance + computation ($\lambda_N \sum N$) +
# constraint cost; for fixed horizons the computation term is identical with and without the value
# function, so any difference there comes from early termination (a violation or reaching the goal
# ends the episode).

# %%
comp = (pd.concat([paired, rl_all], ignore_index=True)
        .groupby(["system", "label"], observed=True)[["diff", "diff_performance", "diff_computation", "diff_constraint"]]
        .mean())
if not comp.empty:
    comp = comp.reset_index()
    comp["label"] = pd.Categorical(comp.label, order(comp.label))
    comp = comp.sort_values(["system", "label"]).set_index(["system", "label"])
comp

# %% [markdown]
# ## Where it helps, and why
#
# The paired difference of an episode is related to what happened in it.
#
# * **Cart-pendulum**: a short horizon without terminal cost does not see far enough to keep the
#   pole and cart inside their bounds; the value function supplies the missing cost-to-go. So we
#   split the episodes by whether the run *without* the value function violated a constraint, and
#   look at the initial pole angle $|\beta_0|$ (a large initial tilt is the hard case).
# * **Collision avoidance**: the value function can pull the vehicle towards the goal past an
#   obstacle it would otherwise get stuck in front of. We look at the minimal clearance to the
#   true obstacles of the run without the value function, whether the goal was reached, and the
#   episode length.

# %%
def episode_features(steps: pd.DataFrame) -> pd.DataFrame:
    """Per (system, policy, seed, vf, episode): min clearance, initial state; per episode the initial |beta|."""
    if steps.empty:
        return pd.DataFrame()
    keys = ["system", "kind", "N_fixed", "seed", "vf", "episode"]
    agg = {"t": "max"}
    if "clearance" in steps:
        agg["clearance"] = "min"
    f = steps.groupby(keys, as_index=False).agg(agg).rename(columns={"t": "t_last", "clearance": "min_clearance"})
    return f


feats = episode_features(steps)
paired_f = paired.copy()
if feats.empty:
    display(Markdown("**No per-step features** (minimum clearance, initial state): the step records "
                     "`reports/eval/<system>_{fixed,rl}_steps.parquet` are missing (see Inputs above), so the "
                     "tables below show the episode costs only."))
else:
    nov = feats[~feats.vf].drop(columns="vf").add_suffix("_novf").rename(columns={f"{k}_novf": k for k in
                                                                                   ["system", "kind", "N_fixed", "seed", "episode"]})
    paired_f = paired_f.merge(nov, on=["system", "kind", "N_fixed", "seed", "episode"], how="left")
    if "x2" in steps:
        # the initial state of a test episode is the same for every policy: take it from any run at t = 0
        init = (steps[(steps.system == "cart_pendulum") & (steps.t == 0)].groupby("episode")
                [["x0", "x2", "x3"]].first().rename(columns={"x0": "eta0", "x2": "beta0", "x3": "omega0"}))
        init["abs_beta0"] = init.beta0.abs()
        paired_f = paired_f.merge(init, left_on="episode", right_index=True, how="left")
        paired_f.loc[paired_f.system != "cart_pendulum", ["eta0", "beta0", "omega0", "abs_beta0"]] = np.nan

# %% [markdown]
# ### Cart-pendulum: constraint violations and the initial pole angle

# %%
def pairs_of(system: str) -> pd.DataFrame:
    """The paired rows of ``system``; when there are none, says so (and what would provide them)."""
    d = paired_f[paired_f.system == system]
    if d.empty:
        print(f"no {TITLES[system]} pairs: needs its evaluation records with and without the value function "
              "(see Inputs)")
    return d


cart = pairs_of("cart_pendulum")
if not cart.empty:
    viol = (cart.groupby("label", observed=True)
            .agg(episodes=("diff", "size"),
                 violated_without_V=("violation_novf", "sum"),
                 violated_with_V=("violation_vf", "sum"),
                 prevented_by_V=("violation_novf", lambda s: int((s & ~cart.loc[s.index, "violation_vf"]).sum())),
                 caused_by_V=("violation_vf", lambda s: int((s & ~cart.loc[s.index, "violation_novf"]).sum())),
                 mean_diff_if_violated=("diff", lambda s: s[cart.loc[s.index, "violation_novf"]].mean()),
                 mean_diff_if_not=("diff", lambda s: s[~cart.loc[s.index, "violation_novf"]].mean())))
    viol = viol.reindex([l for l in order(viol.index)])
    display(viol)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    c = cart.assign(**{"violated without V": cart.violation_novf})
    np.random.seed(STATS.seed)  # the jitter, as above
    sns.stripplot(data=c, x="label", y="diff", hue="violated without V", order=order(c.label), ax=axes[0],
                  dodge=False, jitter=0.2, alpha=0.7, palette={True: "tab:red", False: "tab:blue"})
    axes[0].axhline(0, color="0.3", lw=1)
    maybe_symlog(axes[0], c["diff"])
    axes[0].set(xlabel="policy", ylabel="without V - with V", title="paired difference by violation (without V)")
    axes[0].tick_params(axis="x", rotation=45)
    if "abs_beta0" in c and c.abs_beta0.notna().any():
        fixed = c[c.kind == "fixed"]
        sns.scatterplot(data=fixed, x="abs_beta0", y="diff", hue="N_fixed", style="violated without V",
                        palette="viridis", ax=axes[1], s=45)
        axes[1].axhline(0, color="0.3", lw=1)
        maybe_symlog(axes[1], fixed["diff"])
        axes[1].set(xlabel=r"initial $|\beta_0|$ (rad)", ylabel="without V - with V",
                    title="fixed horizons: difference vs initial pole angle")
    fig.tight_layout()
    plt.show()
    # rank correlation of the improvement with |beta_0| per horizon (only where it is defined)
    if "abs_beta0" in cart:
        rho = {l: g["diff"].corr(g.abs_beta0, method="spearman") for l, g in cart.groupby("label", observed=True)
               if len(g) >= 3 and g["diff"].nunique() > 1 and g.abs_beta0.nunique() > 1}
        display(pd.Series(rho, name="Spearman(diff, |beta0|)").reindex(order(rho)).to_frame() if rho else
                Markdown("_too few episodes for a rank correlation_"))

# %% [markdown]
# ### Collision avoidance: clearance, goal and episode length

# %%
una = pairs_of("collision_avoidance")
if not una.empty:
    goal = (una.groupby("label", observed=True)
            .agg(episodes=("diff", "size"),
                 goal_without_V=("goal_reached_novf", "sum"), goal_with_V=("goal_reached_vf", "sum"),
                 collisions_without_V=("violation_novf", "sum"), collisions_with_V=("violation_vf", "sum"),
                 mean_steps_without_V=("steps_novf", "mean"), mean_steps_with_V=("steps_vf", "mean"),
                 mean_diff=("diff", "mean")))
    goal = goal.reindex(order(goal.index))
    display(goal)
    u = una.assign(**{"goal reached without V": una.goal_reached_novf,
                      "steps saved by V": una.steps_novf - una.steps_vf})
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    uf, ur = u[u.kind == "fixed"], u[u.kind == "rl"]
    xs = [("min_clearance_novf", "min clearance to true obstacles without V (m)", "difference vs closest approach"),
          ("steps saved by V", "episode steps: without V - with V", "difference vs episode length")]
    for ax, (xcol, xlabel, title) in zip(axes, xs):
        if xcol not in u or u[xcol].isna().all():
            ax.set_visible(False)
            continue
        if not uf.empty:
            sns.scatterplot(data=uf, x=xcol, y="diff", hue="N_fixed", palette="viridis", style="goal reached without V",
                            ax=ax, s=45, legend=ax is axes[0])
        if not ur.empty:
            ax.scatter(ur[xcol], ur["diff"], marker="P", color="tab:red", s=40, alpha=0.8, label="RL (all seeds)")
        ax.axhline(0, color="0.3", lw=1)
        maybe_symlog(ax, u["diff"])
        ax.axvline(0, color="tab:red" if xcol.startswith("min") else "0.3", lw=1, ls="--" if xcol.startswith("min") else "-")
        ax.set(xlabel=xlabel, ylabel="without V - with V", title=title)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    plt.show()

# %% [markdown]
# ### Relation to the horizon
#
# The paper's claim is about *where* along the horizon axis the value function matters: near the
# horizon at which the cost without value function changes abruptly (short horizons that fail vs
# long enough ones). Below, per system, the mean cost of the fixed horizons with and without the
# value function, and the horizon step with the largest drop of the cost without it.

# %%
fx = ablation[ablation.kind == "fixed"].copy()
abrupt = {}
if fx.empty:
    print("no fixed-horizon pairs: needs reports/eval/<system>_fixed_episodes.csv with and without the value function (stage evaluate_fixed_horizons)")
else:
    fig, axes = plt.subplots(1, len(systems_present), figsize=(6.5 * len(systems_present), 3.8), squeeze=False)
    for j, system in enumerate(systems_present):
        f = fx[fx.system == system].sort_values("N_fixed")
        ax = axes[0, j]
        ax.plot(f.N_fixed, f.mean_novf, "o-", label="without V")
        ax.plot(f.N_fixed, f.mean_vf, "s-", label="with V")
        if len(f) >= 2:
            drops = -np.diff(f.mean_novf.to_numpy())
            k = int(np.nanargmax(np.abs(drops)))
            n0, n1 = int(f.N_fixed.iloc[k]), int(f.N_fixed.iloc[k + 1])
            abrupt[system] = (n0, n1, float(drops[k]))
            ax.axvspan(n0, n1, color="tab:orange", alpha=0.15, label="largest change without V")
        maybe_symlog(ax, f[["mean_novf", "mean_vf"]].to_numpy(float))
        ax.set(title=TITLES[system], xlabel="fixed horizon N", ylabel="mean total cost")
        ax.legend(fontsize=8)
    fig.tight_layout()
    plt.show()

# %% [markdown]
# ## The fitted value functions
#
# $V(z) = z^\top P z + q^\top z + c$ with $z = [x, p]$ ($p$: the reference at the terminal step
# for the cart-pendulum, the goal for the unicycle) and $P \succeq 0$. Its eigenvalues show how
# strongly and in how many directions the terminal cost curves. Note that the MPC weights it by
# $\gamma^N$ ($\gamma = 0.97$: 0.86 at $N = 5$, 0.22 at $N = 50$), and that with a longer horizon
# the terminal state is closer to the steady state, so a flatter $V$ is expected there.

# %%
vf_rows = []
for system in SYSTEMS:
    for path in sorted(rec.model_fixed_dir(system).glob("r0/N*/value_function.json")):  # replicate 0 of each horizon
        vf_rows.append({"system": system, "label": f"N={int(path.parent.name[1:])}", "path": path})
    for path in sorted(rec.model_rl_dir(system).glob("seed*/value_function.json")):
        vf_rows.append({"system": system, "label": f"RL s{int(path.parent.name[4:])}", "path": path})
eig_rows = []
for r in vf_rows:
    try:
        vf = QuadraticValueFunction.load(r["path"])
    except (ValueError, KeyError, json.JSONDecodeError) as exc:
        print(f"skipping {r['path']}: {exc}")
        continue
    ev = np.sort(np.linalg.eigvalsh(vf.P))[::-1]
    for i, e in enumerate(ev):
        eig_rows.append({"system": r["system"], "label": r["label"], "rank": i + 1, "eigenvalue": float(e)})
eigs = pd.DataFrame(eig_rows)
if eigs.empty:
    print(f"no value_function.json under {rec.data}/fixed or {rec.data}/rl: written by collect_fixed_horizon and train_horizon_policy")
else:
    summary_P = (eigs.groupby(["system", "label"]).eigenvalue
                 .agg(largest="max", smallest="min", trace="sum",
                      rank=lambda e: int((e > 1e-8 * max(1.0, e.max())).sum())))
    summary_P = summary_P.reset_index()
    summary_P["label"] = pd.Categorical(summary_P.label, order(summary_P.label))
    display(summary_P.sort_values(["system", "label"]).set_index(["system", "label"]))
    labs = order(eigs.label)
    pos = {l: i for i, l in enumerate(labs)}
    e = eigs.assign(eigenvalue=eigs.eigenvalue.clip(lower=1e-6), x=eigs.label.map(pos))
    sys_eig = [s for s in SYSTEMS if (e.system == s).any()]
    ranks = sorted(e["rank"].unique())
    colors = dict(zip(ranks, sns.color_palette("crest", len(ranks))))
    fig, axes = plt.subplots(1, len(sys_eig), figsize=(6.5 * len(sys_eig), 3.8), squeeze=False)
    for ax, system in zip(axes[0], sys_eig):
        es = e[e.system == system]
        for k in ranks:
            ek = es[es["rank"] == k]
            fixed = ek[ek.label.str.startswith("N=")]
            ax.plot(fixed.x, fixed.eigenvalue, "o-", color=colors[k], ms=4, label=f"{k}")  # along the horizons
            rl_k = ek[~ek.label.str.startswith("N=")]
            ax.plot(rl_k.x, rl_k.eigenvalue, "o", color=colors[k], ms=5)  # RL seeds: points only
        ax.set_yscale("log")
        ax.set_xticks(range(len(labs)), labs, rotation=45)
        ax.set(title=TITLES[system], xlabel="policy", ylabel="eigenvalue of P (clipped at 1e-6)")
        ax.legend(title="eigenvalue rank", fontsize=7, ncol=len(ranks))
    fig.tight_layout()
    plt.show()

# %% [markdown]
# ## Summary

# %%
def fmt_row(r) -> str:
    ci = f"[{r.lo:+.3g}, {r.hi:+.3g}]" if np.isfinite(r.lo) else "(n/a)"
    pct = f"{r.pct:+.1f} %" if np.isfinite(r.pct) else "n/a"
    return f"{r.label}: {r.mean_diff:+.3g} ({pct}), 95 % CI {ci}, n = {r.n}"


lines = []
for system in systems_present:
    a = ablation[ablation.system == system]
    f = a[a.kind == "fixed"].dropna(subset=["mean_diff"])
    rl = a[a.kind == "rl"].dropna(subset=["mean_diff"])
    pooled = a[a.kind == "rl_all"]
    lines.append(f"**{TITLES[system]}** ({int(a.n.max())} paired test episodes per policy)")
    if not f.empty:
        best = f.loc[f.pct.fillna(f.mean_diff).idxmax()]
        worst = f.loc[f.pct.fillna(f.mean_diff).idxmin()]
        n_pos = int(((f.lo > 0)).sum())
        n_neg = int(((f.hi < 0)).sum())
        lines.append(f"- Fixed horizons: the relative improvement is largest at {fmt_row(best)}; smallest at {fmt_row(worst)}. "
                     f"Its CI lies above zero for {n_pos} of {len(f)} horizons and below zero for {n_neg}.")
        long_ = f[f.N_fixed == f.N_fixed.max()].iloc[0]
        lines.append(f"- Longest horizon {fmt_row(long_)}.")
        if system in abrupt:
            n0, n1, drop = abrupt[system]
            near = f[f.N_fixed.isin([n0, n1])]
            lines.append(f"- The cost without V changes most between N={n0} and N={n1} ({drop:+.3g}); the mean "
                         f"improvement there is {near.pct.mean():+.1f} % against {f[~f.N_fixed.isin([n0, n1])].pct.mean():+.1f} % "
                         f"elsewhere." if len(f) > 2 else
                         f"- The cost without V changes by {drop:+.3g} between N={n0} and N={n1}.")
    if not rl.empty:
        lines.append("- RL per seed: " + "; ".join(fmt_row(r) for r in rl.itertuples()) + ".")
    if not pooled.empty and np.isfinite(pooled.iloc[0].mean_diff):
        lines.append(f"- RL pooled over seeds: {fmt_row(pooled.iloc[0])}.")
    if system == "cart_pendulum" and not cart.empty:
        fc = cart[cart.kind == "fixed"]
        prevented = int((fc.violation_novf & ~fc.violation_vf).sum())
        caused = int((fc.violation_vf & ~fc.violation_novf).sum())
        lines.append(f"- Constraint violations (fixed horizons): {int(fc.violation_novf.sum())} of {len(fc)} "
                     f"episodes without V, {int(fc.violation_vf.sum())} with V; V prevented {prevented} and caused "
                     f"{caused}. Mean improvement {fc.loc[fc.violation_novf, 'diff'].mean():+.3g} in episodes that "
                     f"violated without V, {fc.loc[~fc.violation_novf, 'diff'].mean():+.3g} in the others.")
    if system == "collision_avoidance" and not una.empty:
        fu = una[una.kind == "fixed"]
        lines.append(f"- Goal reached (fixed horizons): {int(fu.goal_reached_novf.sum())} of {len(fu)} episodes "
                     f"without V, {int(fu.goal_reached_vf.sum())} with V; collisions {int(fu.violation_novf.sum())} "
                     f"without, {int(fu.violation_vf.sum())} with V.")
    lines.append("")
if not eigs.empty:
    for system in SYSTEMS:
        e = eigs[(eigs.system == system) & eigs.label.str.startswith("N=")]
        if e.empty:
            continue
        tr = e.groupby("label").eigenvalue.sum()
        tr.index = [int(s[2:]) for s in tr.index]
        tr = tr.sort_index()
        lines.append(f"Value functions, {TITLES[system]}: trace of P {tr.iloc[0]:.3g} at N={tr.index[0]} and "
                     f"{tr.iloc[-1]:.3g} at N={tr.index[-1]}.")
lines.append("")
n_eps = int(ablation.n.max()) if not ablation.empty else 0
lines.append("Paper (Fig. 2): the value function helps most near the horizon where performance changes abruptly, "
             f"long horizons least. Compare with the fixed-horizon lines above; with {n_eps} test episodes per "
             f"policy and {N_BOOT} bootstrap resamples, a CI that excludes zero is the evidence that counts.")
display(Markdown("\n".join(lines)))
