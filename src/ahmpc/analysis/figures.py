"""Figures of the study (seaborn + matplotlib, headless), from the saved records only.

Every ``fig_*`` function takes loaded data and returns a :class:`matplotlib.figure.Figure`;
:func:`make_figures` loads the records of a project root and writes
``reports/figures/<name>.png`` and ``.pdf``; :func:`draw` is one job of the stage ``figures``
(one figure, or one system's performance profile), which runs them side by side:

* ``test_costs`` (paper Fig. 3), ``vf_improvement`` (Fig. 2), ``training_curves`` (Fig. 4),
  ``ca_episode`` (Fig. 1);
* [ours] ``solve_time`` (measured solve time against N), ``rl_horizons`` (the horizon the RL
  policy picks along test episodes, next to the state that explains it) and ``ablations``
  (the unicycle MPC's solver and value-function features, stage ``ablations``).

Colours: fixed horizons take one sequential palette (short = light, long = dark), the RL
policy is always the same highlight colour.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402
from matplotlib.patches import Circle, Patch  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from ahmpc.analysis import statistics  # noqa: E402
from ahmpc.analysis.markdown import FIGURES, SYSTEM_TITLES  # noqa: E402
from ahmpc.analysis.metrics import system_metrics  # noqa: E402
from ahmpc.config import ABLATIONS_WITHOUT_VALUE_FUNCTION, SYSTEMS, Config  # noqa: E402
from ahmpc.rollout import records as rec  # noqa: E402

RL_COLOR = "#d62728"
PART_COLORS = {"performance": "#4c72b0", "computation": "#dd8452", "constraint": "#8c8c8c"}
CLIP_FACTOR = 4.0  # test_costs: y axis cut at this multiple of the cheapest policy
MIN_FIT_SOLVES = 5  # solve_time: horizons with fewer solves are shown but not fitted
VF_CLIP = 100.0  # vf_improvement: y axis cut at -100 % (the value function doubled the cost)
FIGURE_NAMES = tuple(FIGURES)
PROFILE = "performance_profile"  # the stage's jobs performance_profile_<system> (evaluation set)
FORMATS = ("png", "pdf")
DPI = 150  # of the PNGs
TITLES = SYSTEM_TITLES


def style() -> None:
    sns.set_theme(context="paper", style="whitegrid", font_scale=1.1)
    plt.rcParams.update({"figure.dpi": 100, "savefig.dpi": DPI, "savefig.bbox": "tight",
                         "axes.titleweight": "bold", "legend.frameon": True})


def horizon_colors(horizons) -> dict[int, tuple]:
    horizons = sorted(set(int(h) for h in horizons))
    pal = sns.color_palette("crest", max(len(horizons), 2))
    return {h: pal[i] for i, h in enumerate(horizons)}


def policy_color(policy: str, colors: dict[int, tuple]) -> Any:
    n = rec.horizon_of(policy)
    return RL_COLOR if n is None else colors.get(n, "grey")


def _highlight_rl_ticks(ax) -> None:
    for lab in ax.get_xticklabels():
        if lab.get_text() == rec.RL:
            lab.set_color(RL_COLOR)
            lab.set_fontweight("bold")


# ---------------------------------------------------------------------------- data
def load_test_episodes(root: Path, system: str) -> list[dict]:
    from ahmpc.rollout.episode_sets import load_test_set

    path = rec.require(rec.Records(root).test_set(system), "make_episode_sets")
    return load_test_set(path, system)


def _rl_seed(df: pd.DataFrame, seed: int = 0) -> int:
    seeds = sorted(int(s) for s in df.loc[df.policy == rec.RL, "seed"].unique())
    if not seeds:
        raise ValueError("no RL records")
    return seed if seed in seeds else seeds[0]


# ------------------------------------------------------------------------- figures
def system_panels(data: dict[str, dict], width: float, height: float) -> tuple[plt.Figure, list[tuple[Any, str]]]:
    """A figure with one axis per system side by side, each ``width`` x ``height`` inches: (fig, [(ax, system)])."""
    systems = list(data)
    fig, axes = plt.subplots(1, len(systems), figsize=(width * len(systems), height), squeeze=False)
    return fig, list(zip(axes[0], systems))


def fig_test_costs(data: dict[str, dict], clip_factor: float = CLIP_FACTOR) -> plt.Figure:
    """Stacked mean episode cost per policy with the value function, one panel per system."""
    fig, panels = system_panels(data, 6.2, 4.4)
    for ax, system in panels:
        stats = data[system]["stats"].xs(True, level="vf")
        policies = rec.policy_order(stats.index)
        stats = stats.loc[policies]
        x = np.arange(len(policies))
        bottom = np.zeros(len(policies))
        for part in ("performance", "computation", "constraint"):
            vals = stats[f"{part}_mean"].to_numpy(dtype=float)
            ax.bar(x, vals, bottom=bottom, color=PART_COLORS[part], label=part, width=0.75,
                   edgecolor=[RL_COLOR if p == rec.RL else "white" for p in policies],
                   linewidth=[2.0 if p == rec.RL else 0.5 for p in policies])
            bottom += vals
        totals = stats["total_mean"].to_numpy(dtype=float)
        err = np.nan_to_num(stats["total_seed_std"].to_numpy(dtype=float), nan=0.0)
        ax.errorbar(x, totals, yerr=np.where(err > 0, err, np.nan), fmt="none", ecolor="black", capsize=4, lw=1.2)
        finite = totals[np.isfinite(totals)]
        top = float(np.nanmax(totals + err)) * 1.08 if finite.size else 1.0
        limit = clip_factor * float(finite[finite > 0].min()) if (finite > 0).any() else top
        ylim = min(top, limit) if limit < top else top
        ax.set_ylim(0, ylim)
        for xi, tot in zip(x, totals):
            if tot > ylim:
                ax.annotate(f"{tot:.3g}", (xi, ylim), xytext=(0, -4), textcoords="offset points", ha="center",
                            va="top", fontsize=8, color="white", fontweight="bold",
                            bbox=dict(boxstyle="round,pad=0.15", fc="black", alpha=0.6, lw=0))
                ax.plot([xi - 0.3, xi + 0.3], [ylim * 0.985] * 2, color="black", lw=1)
        ax.set_xticks(x, policies, rotation=45 if len(policies) > 6 else 0)
        _highlight_rl_ticks(ax)
        ax.set_xlabel("horizon policy")
        ax.set_ylabel("mean episode cost (–)")
        clipped = (totals > ylim).any()
        ax.set_title(f"{TITLES[system]}: test-set cost with value function"
                     + (f"\n(axis cut at {clip_factor:g}× the cheapest policy)" if clipped else ""))
    handles = [Patch(color=c, label=p) for p, c in PART_COLORS.items()]
    handles.append(Line2D([], [], color="black", marker="_", ls="none", markersize=10, label="RL: ± 1 std over seeds"))
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, bbox_to_anchor=(0.5, 0.0))
    return fig


def fig_vf_improvement(data: dict[str, dict]) -> plt.Figure:
    """Percent improvement of the total from adding the value function, per policy and system."""
    fig, panels = system_panels(data, 6.0, 4.0)
    for ax, system in panels:
        stats, eps, colors = data[system]["stats"], data[system]["eps"], data[system]["colors"]
        imp = statistics.vf_improvement(stats)
        policies = rec.policy_order(imp)
        vals = np.array([imp[p] for p in policies], dtype=float)
        x = np.arange(len(policies))
        ax.bar(x, np.nan_to_num(vals), color=[policy_color(p, colors) for p in policies], width=0.75)
        per_seed = statistics.vf_improvement_per_seed(eps)
        label_at, extremes = vals.copy(), vals.copy()
        if len(per_seed) > 1 and rec.RL in policies:
            i = policies.index(rec.RL)
            sd = float(per_seed.std(ddof=1))
            ax.errorbar([i], [vals[i]], yerr=[sd], fmt="none", ecolor="black", capsize=4)
            ax.scatter(np.full(len(per_seed), i), per_seed.to_numpy(), s=12, color="black", zorder=3,
                       label="RL per seed (bar: ± 1 std)")
            ax.legend(loc="best", fontsize=8)
            rl_ext = np.r_[per_seed.to_numpy(dtype=float), vals[i] + sd, vals[i] - sd]
            label_at[i] = np.nanmax(rl_ext) if vals[i] >= 0 else np.nanmin(rl_ext)
            # error bars may be cut (at most 100 % better is possible with non-negative costs), bars never
            extremes = np.r_[extremes, np.clip(rl_ext, None, max(100.0, float(np.nanmax(np.r_[vals, -np.inf]))))]
        finite = extremes[np.isfinite(extremes)]
        lo = float(min(finite.min(), 0.0)) if finite.size else -1.0
        hi = float(max(finite.max(), 0.0)) if finite.size else 1.0
        clipped = lo < -VF_CLIP
        lo = max(lo, -VF_CLIP)
        for xi, v, at in zip(x, vals, label_at):
            if not np.isfinite(v):
                ax.annotate("n/a", (xi, 0), xytext=(0, 3), textcoords="offset points", ha="center", fontsize=8)
            elif v < -VF_CLIP:
                ax.annotate(f"{v:.3g} %", (xi, lo), xytext=(0, 4), textcoords="offset points", ha="center",
                            va="bottom", fontsize=8, color="white", fontweight="bold",
                            bbox=dict(boxstyle="round,pad=0.15", fc="black", alpha=0.6, lw=0))
            else:
                at = max(at, lo)
                ax.annotate(f"{v:.1f} %", (xi, at), xytext=(0, 3 if v >= 0 else -3), textcoords="offset points",
                            ha="center", va="bottom" if v >= 0 else "top", fontsize=8)
        pad = 0.12 * (hi - lo if hi > lo else 1.0)
        ax.set_ylim(lo - (0 if clipped else pad), hi + pad)
        ax.axhline(0, color="black", lw=0.8)
        ax.set_xticks(x, policies, rotation=45 if len(policies) > 6 else 0)
        _highlight_rl_ticks(ax)
        ax.set_xlabel("horizon policy")
        ax.set_ylabel("improvement with value function (%)")
        ax.set_title(f"{TITLES[system]}: value-function improvement"
                     + (f"\n(axis cut at {-VF_CLIP:g} %: the value function more than doubled the cost)"
                        if clipped else ""))
    fig.tight_layout()
    return fig


def fig_training_curves(data: dict[str, dict]) -> plt.Figure:
    """Mean test cost during training ± one std over seeds, best fixed horizon as reference."""
    fig, panels = system_panels(data, 6.0, 4.0)
    for ax, system in panels:
        curve, m, colors = data[system]["curve"], data[system]["metrics"], data[system]["colors"]
        g = curve.groupby("step")["total"]
        mean, std = g.mean(), g.std(ddof=1).fillna(0.0)
        levels = np.r_[mean.to_numpy(dtype=float), m["best_fixed_cost"] if m["best_fixed_cost"] is not None else np.nan]
        levels = levels[np.isfinite(levels)]
        log = bool(levels.size and levels.min() > 0 and levels.max() / levels.min() > 20)
        floor = 0.5 * levels.min() if log else (0.0 if levels.size and levels.min() >= 0 else -np.inf)
        n_seeds = curve.seed.nunique()
        ax.plot(mean.index, mean.to_numpy(), color=RL_COLOR, lw=2, label=f"RL, mean of {n_seeds} seeds")
        ax.fill_between(mean.index, np.maximum((mean - std).to_numpy(), floor), (mean + std).to_numpy(),
                        color=RL_COLOR, alpha=0.2,
                        lw=0, label="± 1 std over seeds")
        for _, d in curve.groupby("seed"):
            ax.plot(d.step, d.total, color=RL_COLOR, lw=0.6, alpha=0.35)
        n_best = m["best_fixed_horizon"]
        if n_best is not None:
            ax.axhline(m["best_fixed_cost"], color=colors.get(n_best, "black"), ls="--", lw=1.5,
                       label=f"best fixed horizon N={n_best} (with VF)")
        if m["convergence_steps"] is not None:
            ax.axvline(m["convergence_steps"], color="black", ls=":", lw=1,
                       label=f"converged ({100 * m['convergence_tolerance']:.0f} % band): {m['convergence_steps']:,}")
        if log:
            ax.set_yscale("log")
        elif np.isfinite(floor):
            ax.set_ylim(bottom=floor)
        ax.set_xlabel("training step (environment steps)")
        ax.set_ylabel("test-set mean episode cost (–)" + (", log scale" if log else ""))
        ax.set_title(f"{TITLES[system]}: test cost during training")
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def pick_ca_episode(eps: pd.DataFrame, best_fixed: str, seed: int) -> tuple[int, float, float]:
    """Test episode where RL (seed, with VF) and the best fixed horizon (its value function of
    collection replicate 0: one trajectory is drawn) differ most in total cost."""
    rl = eps[(eps.policy == rec.RL) & (eps.seed == seed) & eps.vf].set_index("episode").total
    fx = eps[(eps.policy == best_fixed) & eps.vf & (eps.replicate == 0)].set_index("episode").total
    common = rl.index.intersection(fx.index)
    if common.empty:
        raise ValueError(f"no common episodes of RL seed {seed} and {best_fixed}")
    diff = (rl[common] - fx[common]).abs()
    ep = int(diff.idxmax())
    return ep, float(rl[ep]), float(fx[ep])


def fig_ca_episode(cfg: Config, data: dict, test_episodes: list[dict]) -> plt.Figure:
    """Reference, true and projected obstacles, and the RL and best-fixed paths of one episode."""
    from ahmpc.envs import make_plant

    eps, steps, m, colors = data["eps"], data["steps"], data["metrics"], data["colors"]
    seed = _rl_seed(eps)
    best = f"N={m['best_fixed_horizon']}"
    ep, rl_cost, fx_cost = pick_ca_episode(eps, best, seed)
    plant = make_plant(cfg, "collision_avoidance")
    plant.reset(options={"episode": test_episodes[ep]})
    K = cfg.mpc.horizon_max
    fig, ax = plt.subplots(figsize=(9.0, 6.5))
    path, goal = plant.path, plant.goal
    ax.plot(path[:, 0], path[:, 1], "--", color="tab:orange", lw=1.5, label="reference path", zorder=2)
    ax.plot(*goal, marker="*", ms=14, color="tab:orange", mec="black", ls="none", label="goal", zorder=5)
    # uncertainty cone seen from the start: the projections at every 5th prediction step
    cone = plant.projected_obstacles(K, t=0, pos=np.zeros(2))
    for k in range(0, K, 5):
        for o in cone[k]:
            ax.add_patch(Circle(o[:2], o[2], color="gold", alpha=0.08, lw=0, zorder=1))
    for o in cone[-1]:
        ax.add_patch(Circle(o[:2], o[2], fill=False, ec="goldenrod", lw=1.4, zorder=3))
    # projections at the last prediction step seen from points along the reference
    for j in np.linspace(0, len(path) - 1, 6)[1:-1].astype(int):
        t = min(j, plant.cfg.max_steps - 1)
        for o in plant.projected_obstacles(K, t=t, pos=path[j])[-1]:
            ax.add_patch(Circle(o[:2], o[2], fill=False, ec="goldenrod", lw=0.8, ls=":", zorder=3))
    for o in plant.obstacles:
        ax.add_patch(Circle(o[:2], o[2], color="dimgrey", alpha=0.85, zorder=4))
        ax.add_patch(Circle(o[:2], plant.cfg.soft_radius_factor * o[2], fill=False, ec="dimgrey", lw=0.6,
                            ls="--", zorder=4))
    sel = steps[steps.episode == ep]
    for label, d, color, cost in (
            (f"RL (seed {seed}, with VF)", sel[(sel.policy == rec.RL) & (sel.seed == seed) & sel.vf], RL_COLOR, rl_cost),
            (f"best fixed {best} (with VF)", sel[(sel.policy == best) & sel.vf & (sel.replicate == 0)],
             colors.get(m["best_fixed_horizon"]),
             fx_cost)):
        d = d.sort_values("t")
        if d.empty:
            continue
        ax.plot(d.x0, d.x1, color=color, lw=2.2, label=f"{label}: cost {cost:.3g}", zorder=6)
        end = "X" if d.violation.astype(bool).any() else ("o" if d.goal_reached.astype(bool).any() else "s")
        ax.plot(d.x0.iloc[-1], d.x1.iloc[-1], marker=end, ms=8, color=color, mec="black", ls="none", zorder=7)
    ax.plot(0, 0, marker=">", ms=10, color="tab:blue", mec="black", ls="none", label="start", zorder=7)
    handles, _ = ax.get_legend_handles_labels()
    handles += [Patch(color="dimgrey", label="true obstacle (dashed: 1.5 r soft margin)"),
                Patch(color="gold", alpha=0.4, label=f"projected from the start, k = 0..{K - 1}"),
                Line2D([], [], color="goldenrod", lw=1.4, label=f"projected at k = {K - 1} (from start)"),
                Line2D([], [], color="goldenrod", lw=0.8, ls=":", label=f"projected at k = {K - 1} along the path"),
                Line2D([], [], marker="X", color="grey", ls="none", label="end: collision"),
                Line2D([], [], marker="o", color="grey", ls="none", label="end: goal"),
                Line2D([], [], marker="s", color="grey", ls="none", label="end: time-out")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=8)
    ax.set_aspect("equal")
    # frame everything, at least 0.45 times as tall as wide so the obstacles stay readable
    pts = [path, goal[None], np.zeros((1, 2))] + [np.c_[d.x0, d.x1] for d in (sel,) if not sel.empty]
    circ = np.concatenate([plant.obstacles, cone.reshape(-1, 3)])
    lo = np.minimum(np.concatenate(pts).min(0), (circ[:, :2] - circ[:, 2:]).min(0)) - 0.5
    hi = np.maximum(np.concatenate(pts).max(0), (circ[:, :2] + circ[:, 2:]).max(0)) + 0.5
    span = hi - lo
    if span[1] < 0.45 * span[0]:
        mid = 0.5 * (lo[1] + hi[1])
        lo[1], hi[1] = mid - 0.225 * span[0], mid + 0.225 * span[0]
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Collision avoidance, test episode {ep}: the episode where RL and {best} differ most\n"
                 f"(total cost {rl_cost:.3g} vs {fx_cost:.3g}; the MPC sees the projected obstacles)")
    fig.tight_layout()
    return fig


def solve_time_stats(steps: pd.DataFrame) -> pd.DataFrame:
    """Per N: median, quartiles and count of the measured solve time in ms."""
    ms = steps.assign(ms=1e3 * steps.solve_time_s).groupby("N")["ms"]
    return pd.DataFrame({"median": ms.median(), "q25": ms.quantile(0.25), "q75": ms.quantile(0.75),
                         "count": ms.size()}).sort_index()


def solve_time_fit(stats: pd.DataFrame, min_count: int = MIN_FIT_SOLVES) -> tuple[float, float] | None:
    """Least-squares line ``median_ms = slope * N + intercept`` through the per-N medians.

    Only horizons with at least ``min_count`` solves; every such N has the same weight, so the
    many steps of a fixed horizon do not drown the sparse horizons the RL policy picks.
    """
    s = stats[stats["count"] >= min_count]
    if len(s) < 2:
        s = stats
    if len(s) < 2:
        return None
    slope, icpt = np.polyfit(s.index.to_numpy(dtype=float), s["median"].to_numpy(dtype=float), 1)
    return float(slope), float(icpt)


def fig_solve_time(steps_by_system: dict[str, pd.DataFrame]) -> plt.Figure:
    """Measured solve time against N (median, IQR) with a least-squares line through the medians."""
    fig, panels = system_panels(steps_by_system, 6.0, 4.2)
    for ax, system in panels:
        steps = steps_by_system[system]
        pooled = solve_time_stats(steps)
        top = pooled["count"].max()
        for kind, color, marker, label in (("fixed", "#4c72b0", "o", "fixed-horizon runs"),
                                           ("rl", RL_COLOR, "D", "RL runs")):
            s = solve_time_stats(steps[steps.kind == kind]) if "kind" in steps else pd.DataFrame()
            if s.empty:
                continue
            N = s.index.to_numpy(dtype=float)
            ax.errorbar(N, s["median"], yerr=[s["median"] - s["q25"], s["q75"] - s["median"]], fmt="none",
                        ecolor=color, alpha=0.5, lw=1, capsize=2, zorder=2)
            ax.scatter(N, s["median"], s=10 + 50 * np.sqrt(s["count"] / top), color=color, marker=marker,
                       zorder=3, label=f"{label}: median per N (bar: IQR)")
        fit = solve_time_fit(pooled)
        n_hi = float(pooled.index.max()) if len(pooled) else 1.0
        if fit is not None:
            slope, icpt = fit
            grid = np.linspace(0, n_hi, 50)
            ax.plot(grid, icpt + slope * grid, color="black", lw=1.3, ls="--",
                    label=f"least squares on medians: {slope:.3f} ms · N {'+' if icpt >= 0 else '−'} "
                          f"{abs(icpt):.2f} ms")
        ax.set_xlim(0, n_hi + 2)
        ax.set_ylim(bottom=0)
        ax.set_xlabel("prediction horizon N (steps)")
        ax.set_ylabel("MPC solve time (ms)")
        ax.set_title(f"{TITLES[system]}: measured solve time ({int(pooled['count'].sum()):,} solves)")
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def fig_rl_horizons(data: dict[str, dict], n_episodes: int = 3) -> plt.Figure:
    """The RL horizon along a few test episodes (seed 0, with VF) above the state that explains it."""
    systems = list(data)
    eps_lists = {}
    for system in systems:
        steps = data[system]["steps"]
        seed = _rl_seed(steps)
        rl = steps[(steps.policy == rec.RL) & (steps.seed == seed) & steps.vf]
        eps_lists[system] = (seed, rl, sorted(rl.episode.unique())[:n_episodes])
    ncol = max(len(v[2]) for v in eps_lists.values())
    fig, axes = plt.subplots(2 * len(systems), ncol, figsize=(4.2 * ncol, 2.4 * 2 * len(systems)), squeeze=False)
    for si in range(len(systems)):  # share time within a system's pair of rows only
        for ci in range(ncol):
            axes[2 * si + 1, ci].sharex(axes[2 * si, ci])
    n_max = max(int(data[s]["steps"].N.max()) for s in systems)
    for si, system in enumerate(systems):
        seed, rl, episodes = eps_lists[system]
        for ci in range(ncol):
            ax_n, ax_s = axes[2 * si, ci], axes[2 * si + 1, ci]
            if ci >= len(episodes):
                ax_n.axis("off")
                ax_s.axis("off")
                continue
            d = rl[rl.episode == episodes[ci]].sort_values("t")
            ax_n.step(d.t, d.N, where="post", color=RL_COLOR, lw=1.6)
            ax_n.set_ylim(0, n_max + 2)
            ax_n.set_title(f"{TITLES[system]}, test episode {episodes[ci]} (RL seed {seed}, VF)", fontsize=9)
            if system == "cart_pendulum":
                ax_s.plot(d.t, np.degrees(np.abs(d.x2)), color="#4c72b0", lw=1.4, label="|β|")
                ax_s.set_ylabel("pole angle |β| (deg)" if ci == 0 else "")
                if "reference" in d:
                    ref = d.reference.to_numpy()
                    switches = d.t.to_numpy()[1:][np.abs(np.diff(ref)) > 1e-12]
                    for k, ts in enumerate(switches):
                        for ax in (ax_n, ax_s):
                            ax.axvline(ts, color="black", ls=":", lw=1, label="reference switch" if k == 0 else None)
            else:
                ax_s.plot(d.t, d.clearance, color="#4c72b0", lw=1.4, label="clearance")
                ax_s.axhline(0, color="black", lw=0.8)
                ax_s.set_ylabel("distance to nearest\nobstacle edge (m)" if ci == 0 else "")
            ax_n.set_ylabel("horizon N (steps)" if ci == 0 else "")
            ax_s.set_xlabel("time step t")
            ax_n.tick_params(labelbottom=True)
            if ci == 0 and system == "cart_pendulum":
                handles = [Line2D([], [], color="black", ls=":", label="reference switch")]
                ax_n.legend(handles=handles, loc="upper right", fontsize=7)
    fig.suptitle("Horizon chosen by the RL policy along test episodes", fontweight="bold")
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------- driver
def fig_ablations(abl: pd.DataFrame, defaults: dict[str, str]) -> plt.Figure:
    """Unicycle design choices: cost and solve time per variant of every MPC option (solver,
    starts), cost per variant of every value-function option (``defaults``:
    :func:`statistics.ablation_defaults`)."""
    stats = statistics.ablation_stats(abl)
    present = list(dict.fromkeys(stats.ablation))
    panels = [(a, col, label) for a in ABLATIONS_WITHOUT_VALUE_FUNCTION if a in present
              for col, label in (("total", "mean episode cost (no value function)"),
                                 ("solve_ms", "mean solve time per step (ms)"))]
    panels += [(a, "total", "mean episode cost (with value function)") for a in present
               if a not in ABLATIONS_WITHOUT_VALUE_FUNCTION]
    cols = 4
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax, (ablation, col, ylabel) in zip(axes.flat, panels):
        st = stats[stats.ablation == ablation].copy()
        st["variant"] = [f"{v} (used)" if v == defaults.get(ablation) else v for v in st.variant]
        sns.barplot(data=st, x="N_fixed", y=col, hue="variant", ax=ax, palette="deep")
        if col == "total" and st[col].max() > 20 * max(st[col].min(), 1e-9):
            ax.set_yscale("log")
        ax.set_xlabel("fixed horizon N")
        ax.set_ylabel(ylabel)
        ax.set_title(statistics.ABLATION_TITLES.get(ablation, (ablation,))[0], fontsize=10)
        ax.legend(fontsize=7, title=None)
    fig.suptitle("Collision avoidance: design choices on the validation episodes", fontweight="bold")
    fig.tight_layout()
    return fig


# no creation date in a PDF, so that the same figure gives the same bytes (PNG has none)
METADATA = {"pdf": {"CreationDate": None}, "png": {}}


def save(fig: plt.Figure, out_dir: Path, name: str, formats=FORMATS, dpi: int = DPI) -> list[Path]:
    """``fig`` as ``out_dir/<name>.<format>`` for every format, the same bytes for the same figure."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{name}.{fmt}" for fmt in formats]
    for p in paths:
        fig.savefig(p, dpi=dpi, metadata=METADATA.get(p.suffix[1:], {}))
    plt.close(fig)
    return paths


def load_data(root: Path, systems=SYSTEMS) -> dict[str, dict]:
    """Episode tables, statistics, metrics, curves and step records of every system."""
    data = {}
    for system in systems:
        eps = rec.load_episodes(root, system)
        curve = rec.load_curve(root, system)
        steps = rec.load_steps(root, system)
        stats = statistics.policy_stats(eps)
        horizons = [rec.horizon_of(p) for p in eps.policy.unique() if rec.horizon_of(p) is not None]
        data[system] = {"eps": eps, "curve": curve, "steps": steps, "stats": stats,
                        "metrics": system_metrics(eps, curve, goals=system == "collision_avoidance"), "colors": horizon_colors(horizons)}
    return data


def make_figures(cfg: Config, root: Path, names=FIGURE_NAMES, formats=FORMATS, dpi: int = DPI) -> list[Path]:
    """Write every figure in ``names`` to ``<root>/reports/figures/``; returns the written paths."""
    root = Path(root)
    style()
    data = load_data(root)
    out = rec.Records(root).figures_dir
    makers = {
        "test_costs": lambda: fig_test_costs(data),
        "vf_improvement": lambda: fig_vf_improvement(data),
        "training_curves": lambda: fig_training_curves(data),
        "ca_episode": lambda: fig_ca_episode(cfg, data["collision_avoidance"],
                                             load_test_episodes(root, "collision_avoidance")),
        "solve_time": lambda: fig_solve_time({s: d["steps"] for s, d in data.items()}),
        "rl_horizons": lambda: fig_rl_horizons(data),
        "ablations": lambda: fig_ablations(rec.load_ablations(root), statistics.ablation_defaults(cfg)),
    }
    written = []
    for name in names:
        written += save(makers[name](), out, name, formats, dpi)
    return written


def performance_profiles(cfg: Config, root: Path, systems=SYSTEMS) -> list[Path]:
    """``reports/figures/performance_profile_<system>.png``: the fraction of (run, episode) totals of
    the evaluation set at most tau, per policy (:func:`ahmpc.analysis.metrics.profile_scores`), with
    rliable's bootstrap bands (``statistics`` params)."""
    from ahmpc.analysis.intervals import performance_profile_figure
    from ahmpc.analysis.metrics import profile_scores, protocol_inputs_missing

    st = cfg.statistics
    style()
    written = []
    for system in systems:
        why = protocol_inputs_missing(root, system, evaluated=(rec.BASELINES,))  # the profile shows no headroom rows
        if why is not None:  # the results page says so too
            print(f"[figures] no performance profile of {system}: {why}")
            continue
        written.append(performance_profile_figure(
            profile_scores(root, system), rec.Records(root).performance_profile(system), st.seed, st.reps,
            confidence=st.confidence, title=f"{SYSTEM_TITLES[system]}: evaluation set, with value function"))
    return written


def figure_jobs(names=FIGURE_NAMES, profiles: bool = True, systems=SYSTEMS) -> list[str]:
    """The jobs of the stage ``figures`` for :func:`draw`: every system's performance profile (if
    ``profiles``; the longest jobs, so first), then the figures of ``names``."""
    return [f"{PROFILE}_{system}" for system in systems if profiles] + list(names)


def draw(cfg: Config, root: Path, job: str, formats=FORMATS, dpi: int = DPI) -> list[Path]:
    """One job of the stage ``figures``: the figure ``job`` of :data:`FIGURE_NAMES` (in ``formats``),
    or ``performance_profile_<system>`` (:func:`performance_profiles`, PNG); returns the written paths.
    Each figure is drawn from the records alone, so the jobs may run in any order or side by side."""
    if job in FIGURE_NAMES:
        return make_figures(cfg, root, [job], formats, dpi)
    system = job.removeprefix(f"{PROFILE}_")
    if system == job or system not in SYSTEMS:
        raise ValueError(f"unknown figure {job!r}; expected one of {list(figure_jobs())}")
    return performance_profiles(cfg, root, (system,))
