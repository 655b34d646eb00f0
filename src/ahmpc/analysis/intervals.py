"""Interval estimates of episode costs with rliable (stratified bootstrap): intervals, paired comparisons, headroom, profiles.

What lives here (the report and a stage call these; nothing here reads or writes a record
path except :func:`performance_profile_figure`, which writes the PNG it is given):

- :func:`score_matrices`: tidy episode tables (``reports/eval/<system>_<kind>_episodes.csv``,
  columns ``policy``, ``vf``, ``seed``, ``episode``, ``total``, ...) -> one score matrix per
  policy, shape ``(runs, episodes)``; a *run* is a value-function replicate or a SAC seed
  (column ``seed``; ``-1``, a deterministic policy, is a single run).
- :func:`interval_estimates`: per policy the mean and the IQM of the episode cost with
  stratified-bootstrap confidence intervals (``rliable.library.get_interval_estimates``).
- :func:`paired_comparison`: a policy against a reference (RL against the best fixed
  horizon) as paired per-episode differences with a CI and rliable's probability of
  improvement.
- :func:`best_fixed_horizon`, :func:`oracle_per_episode`, :func:`gap_closed`: the headroom,
  i.e. the per-episode hindsight best fixed horizon and the share of (best fixed - oracle)
  a policy closes.
- :func:`performance_profile_figure`: rliable's performance profile of the episode costs.

Conventions:

- Scores are episode **costs, lower is better**. rliable assumes higher is better where the
  direction matters (probability of improvement, performance profiles); those calls are
  given negated costs or a ``cost <= tau`` profile, so every number returned here reads
  "lower cost is better": a positive ``gain`` means the policy is cheaper than the reference
  and ``probability_of_improvement`` is P(policy cost < reference cost).
- Every bootstrap is drawn from the explicit ``seed`` (``reps`` resamples), which a stage
  takes from ``params.yaml``. rliable 1.2.0's ``StratifiedBootstrap`` draws from numpy's
  *global* generator (its ``update_indices`` calls ``np.random.choice``) and ignores
  ``random_state``; its calls are therefore made inside :func:`_seeded_global_rng`, which
  seeds the global generator and restores its previous state afterwards.
- Resampling is two-level (``task_bootstrap=True`` in rliable terms): episodes are
  resampled (they are draws from the episode distribution, so a CI over a single run still
  has a width) and, within each resampled episode, runs are resampled. Paired statistics
  resample the *same* episodes for every policy and each policy's runs independently
  (:class:`PairedStratifiedBootstrap`), since replicates of different policies are
  independent while episodes are shared. Drawing runs per episode averages away an effect a
  run shares with all its episodes (one bad seed); every paired gain therefore also carries a
  second interval with whole runs resampled (:class:`PairedWholeRunBootstrap`), reported
  beside the first as a sensitivity check (``ci95_whole_runs`` in ``metrics.json``).

A per-step headroom bound (the best horizon *sequence* per episode) is not computed: it is
a dynamic programme over ``N_max ** steps`` horizon sequences through a nonlinear closed
loop with no structure we know to exploit, so only the per-episode oracle is given.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from rliable import metrics as rlm

from ahmpc.analysis.rliable_import import import_library

rly = import_library()  # rliable.library (ahmpc.analysis.rliable_import: arch under pandas 3)

CONFIDENCE = 0.95  # the study's interval level; every function takes it as an argument too


# --------------------------------------------------------------------------- score matrices
def policy_key(policy: str, vf: bool) -> str:
    """Name of a (policy, value function) combination, e.g. ``"N=10/vf"`` or ``"RL/novf"``."""
    return f"{policy}/{'vf' if vf else 'novf'}"


def score_matrices(frame: pd.DataFrame, column: str = "total", run: str = "seed", episode: str = "episode",
                   by: Sequence[str] = ("policy", "vf")) -> dict[str, np.ndarray]:
    """One ``(runs, episodes)`` score matrix per policy of a tidy episode table.

    Args:
        frame: tidy episode rows (one per policy, run and episode).
        column: the score (default the episode total cost).
        run: the column naming the run (replicate or seed).
        episode: the column naming the episode.
        by: the columns that name a policy; with the default ``("policy", "vf")`` the keys
            are :func:`policy_key` strings.

    Raises:
        ValueError: a missing column, a duplicated (policy, run, episode) row, or a policy
            whose runs do not all cover the same episodes (the matrix would have holes).
    """
    by = list(by)
    missing = [c for c in (*by, run, episode, column) if c not in frame.columns]
    if missing:
        raise ValueError(f"episode table lacks column(s) {missing}; it has {list(frame.columns)}")
    out: dict[str, np.ndarray] = {}
    episodes = None
    for values, group in frame.groupby(by, sort=True):
        values = values if isinstance(values, tuple) else (values,)
        key = policy_key(*values) if by == ["policy", "vf"] else "/".join(map(str, values))
        if group.duplicated([run, episode]).any():
            raise ValueError(f"policy {key!r} has duplicated ({run}, {episode}) rows")
        table = group.pivot(index=run, columns=episode, values=column)
        if table.isna().any().any():
            raise ValueError(f"policy {key!r}: not every {run} covers the same episodes")
        if episodes is None:
            episodes = list(table.columns)
        elif list(table.columns) != episodes:
            raise ValueError(f"policy {key!r} covers episodes {list(table.columns)}, others {episodes}")
        out[key] = table.to_numpy(dtype=float)
    return out


def _check_matrix(name: str, scores: np.ndarray) -> np.ndarray:
    scores = np.asarray(scores, dtype=float)
    if scores.ndim != 2 or scores.shape[0] < 1 or scores.shape[1] < 2:
        raise ValueError(f"scores of {name!r} must be a (runs, episodes >= 2) matrix, got shape {scores.shape}")
    if not np.all(np.isfinite(scores)):
        raise ValueError(f"scores of {name!r} contain non-finite values")
    return scores


def _check_bootstrap(seed: int, reps: int, confidence: float) -> None:
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"bootstrap seed must be a non-negative integer, got {seed!r}")
    if not isinstance(reps, (int, np.integer)) or reps < 100:
        raise ValueError(f"bootstrap reps must be an integer >= 100, got {reps!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")


@contextlib.contextmanager
def _seeded_global_rng(seed: int) -> Iterator[None]:
    """Seed numpy's global generator for rliable's draws, restoring its state afterwards."""
    state = np.random.get_state()
    np.random.seed(int(seed))
    try:
        yield
    finally:
        np.random.set_state(state)


# ----------------------------------------------------------------------- per-policy intervals
def iqm(scores: np.ndarray) -> float:
    """rliable's ``aggregate_iqm`` (scipy's ``trim_mean`` of all cells, 25 % cut at each end), bit
    for bit, without scipy's argument handling on every call: the bootstrap calls it once per
    draw, and that handling was most of the report's time."""
    a = np.ravel(scores)
    cut = int(0.25 * a.size)
    return np.mean(np.partition(a, (cut, a.size - cut - 1))[cut:a.size - cut], axis=0)


def _mean_and_iqm(scores: np.ndarray) -> np.ndarray:
    return np.array([rlm.aggregate_mean(scores), iqm(scores)])


def interval_estimates(scores: Mapping[str, np.ndarray], seed: int, reps: int,
                       confidence: float = CONFIDENCE) -> pd.DataFrame:
    """Mean and IQM of every policy's episode costs with stratified-bootstrap CIs.

    Args:
        scores: policy -> ``(runs, episodes)`` cost matrix (:func:`score_matrices`).
        seed, reps: the bootstrap's seed and number of resamples (from ``params.yaml``).
        confidence: interval level.

    Returns:
        One row per policy: ``policy, runs, episodes, mean, mean_lo, mean_hi, iqm, iqm_lo,
        iqm_hi`` (the mean is over runs and episodes; the IQM the 25 % trimmed mean of all
        run x episode costs, rliable's ``aggregate_iqm``).
    """
    _check_bootstrap(seed, reps, confidence)
    checked = {k: _check_matrix(k, v) for k, v in scores.items()}
    with _seeded_global_rng(seed):
        point, interval = rly.get_interval_estimates(checked, _mean_and_iqm, task_bootstrap=True, reps=reps,
                                                     confidence_interval_size=confidence)
    rows = []
    for key, s in checked.items():
        (m, iqm), ci = point[key], interval[key]
        rows.append({"policy": key, "runs": s.shape[0], "episodes": s.shape[1],
                     "mean": float(m), "mean_lo": float(ci[0, 0]), "mean_hi": float(ci[1, 0]),
                     "iqm": float(iqm), "iqm_lo": float(ci[0, 1]), "iqm_hi": float(ci[1, 1])})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- paired statistics
class PairedStratifiedBootstrap(rly.StratifiedIndependentBootstrap):
    """rliable's stratified bootstrap over several ``(runs_i, episodes)`` matrices, paired by episode.

    rliable's :class:`~rliable.library.StratifiedIndependentBootstrap` resamples each
    matrix's runs independently within every episode but keeps the episodes fixed; here one
    resample of the episodes (columns) is drawn per replication and shared by all matrices,
    as a paired comparison on common episodes needs. Draws come from the bootstrap's own
    seeded generator (``seed=``), not numpy's global one.
    """

    def update_indices(self):
        n_episodes = self._args_shapes[0][1]
        episodes = self.generator.integers(n_episodes, size=(1, n_episodes))
        pos = [(self.generator.integers(n_runs, size=self._run_draw_shape(shape)), episodes)
               for n_runs, shape in zip(self._num_arg_items, self._args_shapes)]
        return pos, {}

    @staticmethod
    def _run_draw_shape(shape: tuple[int, int]) -> tuple[int, int]:
        """A run index per (run, episode) cell: each episode draws its own runs."""
        return shape


class PairedWholeRunBootstrap(PairedStratifiedBootstrap):
    """:class:`PairedStratifiedBootstrap` with whole runs resampled: one draw of run indices per
    replication, shared by every episode (a broadcast ``(runs, 1)`` index).

    A run (a SAC seed, a value-function replicate) is one training or collection whose effect is
    shared by all episodes; drawing runs per episode averages that effect away, drawing whole
    runs keeps it in the interval (a cluster bootstrap over runs, crossed with the episodes).
    With few runs (3 or 5 here) it is a coarse but honest sensitivity check of a verdict.
    """

    @staticmethod
    def _run_draw_shape(shape: tuple[int, int]) -> tuple[int, int]:
        return (shape[0], 1)


class PairedRunsBootstrap(PairedStratifiedBootstrap):
    """:class:`PairedWholeRunBootstrap` for sides whose run ``r`` belongs together (run ``r`` of
    every side shares a seed, e.g. the collection seed of value-function replicate ``r`` in the
    ablations): one draw of run indices per replication, shared by every episode and every side.
    A seed's effect common to both sides then cancels in the gain, as it does in the data."""

    def update_indices(self):
        n_runs, n_episodes = self._args_shapes[0]  # every side's, checked by _paired_interval
        episodes = self.generator.integers(n_episodes, size=(1, n_episodes))
        runs = self.generator.integers(n_runs, size=(n_runs, 1))
        return [(runs, episodes) for _ in self._args_shapes], {}


def _paired_interval(matrices: Sequence[np.ndarray], func: Callable[..., np.ndarray], seed: int, reps: int,
                     confidence: float, bootstrap: type[PairedStratifiedBootstrap] = PairedStratifiedBootstrap
                     ) -> np.ndarray:
    """``(2, k)`` percentile CI of ``func(*matrices)`` under ``bootstrap`` (one of the paired
    bootstraps above; :class:`PairedRunsBootstrap` needs the same runs on every side)."""
    n_episodes = {m.shape[1] for m in matrices}
    if len(n_episodes) != 1:
        raise ValueError(f"paired statistics need the same episodes for every policy, got {sorted(n_episodes)} episodes")
    n_runs = {m.shape[0] for m in matrices}
    if bootstrap is PairedRunsBootstrap and len(n_runs) != 1:
        raise ValueError(f"paired runs need the same number of runs on every side, got {sorted(n_runs)}")
    bs = bootstrap(*matrices, seed=int(seed))
    return bs.conf_int(func, reps=reps, size=confidence, method="percentile")


@dataclass(frozen=True)
class PairedComparison:
    """A policy against a reference on common episodes (costs; positive gain = policy cheaper).

    Attributes:
        gain: mean cost of the reference minus that of the policy (over runs and episodes).
        gain_ci: its CI ``(lo, hi)``.
        relative_gain: ``gain`` as a share of the reference's mean cost.
        relative_gain_ci: its CI.
        probability_of_improvement: rliable's P(policy cost < reference cost), averaged
            over episodes (0.5: indistinguishable; ties count one half).
        probability_of_improvement_ci: its CI.
        episode_gain: per-episode gain (reference minus policy, each averaged over its runs).
        confidence: the interval level.
        gain_ci_whole_runs: the gain's CI with whole runs resampled (:class:`PairedWholeRunBootstrap`,
            same seed): wider when one run is cheaper or dearer in every episode; with
            ``paired_runs``, run ``r`` of both sides drawn together (:class:`PairedRunsBootstrap`).
        paired_runs: whether :attr:`gain_ci_whole_runs` paired the runs of the two sides.
    """

    gain: float
    gain_ci: tuple[float, float]
    relative_gain: float
    relative_gain_ci: tuple[float, float]
    probability_of_improvement: float
    probability_of_improvement_ci: tuple[float, float]
    episode_gain: np.ndarray
    confidence: float
    gain_ci_whole_runs: tuple[float, float]
    paired_runs: bool = False

    @property
    def verdict(self) -> str:
        """``better`` / ``worse`` if the gain's CI excludes 0, else ``not distinguishable``."""
        return _verdict(self.gain_ci)

    @property
    def verdict_whole_runs(self) -> str:
        """:attr:`verdict` under :attr:`gain_ci_whole_runs`."""
        return _verdict(self.gain_ci_whole_runs)

    def as_dict(self) -> dict:
        """JSON-ready: ``mean_gain``, ``ci95`` (the level is ``confidence``), ... as in ``metrics.json``."""
        return {"mean_gain": self.gain, "ci95": list(self.gain_ci), "relative_gain": self.relative_gain,
                "relative_gain_ci95": list(self.relative_gain_ci),
                "probability_of_improvement": self.probability_of_improvement,
                "probability_of_improvement_ci95": list(self.probability_of_improvement_ci),
                "confidence": self.confidence, "verdict": self.verdict,
                "ci95_whole_runs": list(self.gain_ci_whole_runs), "verdict_whole_runs": self.verdict_whole_runs}


def _verdict(ci: tuple[float, float]) -> str:
    lo, hi = ci
    return "better" if lo > 0 else "worse" if hi < 0 else "not distinguishable"


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(cost of ``x`` < cost of ``y``) per episode over all run pairs, ties one half, averaged over episodes.

    The same number as ``rliable.metrics.probability_of_improvement(-x, -y)`` (its
    Mann-Whitney U over ``runs_x * runs_y`` per episode; ``tests/test_intervals.py`` checks
    the equality), computed for all episodes at once: rliable's loop of one ``mannwhitneyu``
    call per episode dominates a bootstrap's run time (about 50 s for 2,000 resamples of
    10 episodes here).
    """
    lower = x[:, None, :] < y[None, :, :]
    tie = x[:, None, :] == y[None, :, :]
    return float(np.mean(lower + 0.5 * tie))


def _paired_gain(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.array([rlm.aggregate_mean(ref) - rlm.aggregate_mean(x)])


def _paired_statistics(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    gain = _paired_gain(x, ref)[0]
    return np.array([gain, gain / rlm.aggregate_mean(ref), probability_of_improvement(x, ref)])


def paired_comparison(scores: np.ndarray, reference: np.ndarray, seed: int, reps: int,
                      confidence: float = CONFIDENCE, paired_runs: bool = False) -> PairedComparison:
    """Paired per-episode comparison of ``scores`` (the policy) against ``reference``.

    Both are ``(runs, episodes)`` cost matrices on the same episodes in the same order;
    their run counts may differ (e.g. 5 SAC seeds against 3 value-function replicates, or
    a deterministic reference with one run). ``paired_runs``: row ``r`` of both comes from the
    same seed (equal run counts), so the whole-run interval draws the runs of both sides together.
    """
    _check_bootstrap(seed, reps, confidence)
    x, ref = _check_matrix("policy", scores), _check_matrix("reference", reference)
    if x.shape[1] != ref.shape[1]:
        raise ValueError(f"policy has {x.shape[1]} episodes, reference {ref.shape[1]}: a paired comparison needs the same")
    if rlm.aggregate_mean(ref) <= 0:
        raise ValueError("the reference's mean cost must be positive for a relative gain")
    point = _paired_statistics(x, ref)
    # the point estimate by rliable itself (higher is better there, so costs enter negated)
    point[2] = rlm.probability_of_improvement(-x, -ref)
    ci = _paired_interval([x, ref], _paired_statistics, seed, reps, confidence)
    whole = _paired_interval([x, ref], _paired_gain, seed, reps, confidence,
                             PairedRunsBootstrap if paired_runs else PairedWholeRunBootstrap)
    return PairedComparison(
        gain=float(point[0]), gain_ci=(float(ci[0, 0]), float(ci[1, 0])),
        relative_gain=float(point[1]), relative_gain_ci=(float(ci[0, 1]), float(ci[1, 1])),
        probability_of_improvement=float(point[2]),
        probability_of_improvement_ci=(float(ci[0, 2]), float(ci[1, 2])),
        episode_gain=ref.mean(axis=0) - x.mean(axis=0), confidence=confidence,
        gain_ci_whole_runs=(float(whole[0, 0]), float(whole[1, 0])), paired_runs=paired_runs,
    )


# ------------------------------------------------------------------------------------ headroom
def _fixed_horizon_means(fixed: pd.DataFrame, column: str, run: str) -> pd.DataFrame:
    """Episodes x horizons table of each fixed horizon's cost averaged over its runs."""
    need = ["N_fixed", "episode", run, column]
    missing = [c for c in need if c not in fixed.columns]
    if missing:
        raise ValueError(f"fixed-horizon table lacks column(s) {missing}")
    if "vf" in fixed.columns and fixed["vf"].nunique() > 1:
        raise ValueError("fixed-horizon table mixes vf=True and vf=False rows: select one setting first")
    if fixed.empty:
        raise ValueError("fixed-horizon table is empty")
    table = fixed.groupby(["episode", "N_fixed"])[column].mean().unstack("N_fixed")
    if table.isna().any().any():
        raise ValueError("fixed-horizon table: not every horizon covers every episode")
    return table


def fixed_horizon_means(fixed: pd.DataFrame, column: str = "total", run: str = "seed") -> pd.Series:
    """Each fixed horizon's mean cost over runs and episodes, indexed by ``N_fixed`` (ascending)."""
    return _fixed_horizon_means(fixed, column, run).mean(axis=0).sort_index()


def best_fixed_horizon(fixed: pd.DataFrame, column: str = "total", run: str = "seed") -> int:
    """The fixed horizon with the lowest mean cost over runs and episodes (ties: the shorter).

    Call it on the **validation** episodes: chosen and scored on the same episodes it is
    biased in the fixed horizon's favour.
    """
    means = fixed_horizon_means(fixed, column, run)
    return int(means.index[np.argmin(means.to_numpy())])


def oracle_per_episode(fixed: pd.DataFrame, column: str = "total", run: str = "seed") -> pd.DataFrame:
    """Per episode the fixed horizon that was cheapest in hindsight, as a policy's episode rows.

    ``fixed`` holds the fixed-horizon episode rows of one value-function setting (columns
    ``N_fixed``, ``episode``, ``run``, ``column``). Per episode the oracle picks the horizon
    with the lowest cost averaged over that horizon's runs (ties: the shorter horizon); its
    rows are that horizon's runs on that episode, so the oracle has as many runs as the
    horizons it picks (which must agree). Choosing on the run mean rather than per run
    keeps the oracle from profiting from the replicate noise of the minimum.

    Returns:
        Rows ``policy = "oracle"``, ``kind = "oracle"``, ``vf`` (if ``fixed`` has it),
        ``N_fixed`` (the chosen horizon), ``seed`` (run index 0.. or -1 for one run),
        ``episode``, ``column``: the same shape as any policy's table, for
        :func:`score_matrices`.
    """
    table = _fixed_horizon_means(fixed, column, run)
    horizons = table.columns.to_numpy()
    chosen = horizons[np.argmin(table.to_numpy(), axis=1)]  # argmin takes the first: the shorter
    runs = fixed.groupby("N_fixed")[run].nunique()
    if runs.loc[np.unique(chosen)].nunique() > 1:
        raise ValueError(f"the oracle picks horizons with different numbers of runs ({runs.loc[np.unique(chosen)].to_dict()}): "
                         "its score matrix would have holes")
    rows = []
    for episode, N in zip(table.index, chosen):
        picked = fixed[(fixed["episode"] == episode) & (fixed["N_fixed"] == N)].sort_values(run)
        for i, value in enumerate(picked[column]):
            row = {"policy": "oracle", "kind": "oracle", "N_fixed": int(N),
                   "seed": i if len(picked) > 1 else -1, "episode": episode, column: float(value)}
            if "vf" in fixed.columns:
                row["vf"] = bool(picked["vf"].iloc[0])
            rows.append(row)
    return pd.DataFrame(rows)


def _gap_closed(x: np.ndarray, best: np.ndarray, oracle: np.ndarray) -> np.ndarray:
    headroom = rlm.aggregate_mean(best) - rlm.aggregate_mean(oracle)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.array([(rlm.aggregate_mean(best) - rlm.aggregate_mean(x)) / headroom])


@dataclass(frozen=True)
class GapClosed:
    """Share of the headroom (best fixed minus oracle mean cost) that a policy closes.

    1: the policy is as cheap as the oracle; 0: as the best fixed horizon; negative: worse
    than the best fixed horizon; above 1: cheaper than the per-episode oracle (possible, since
    a policy may switch horizons within an episode). ``nan`` when there is no headroom.
    """

    share: float
    ci: tuple[float, float]
    headroom: float
    confidence: float

    def as_dict(self) -> dict:
        return {"gap_closed": self.share, "ci95": list(self.ci), "headroom": self.headroom,
                "confidence": self.confidence}


def gap_closed(scores: np.ndarray, best_fixed: np.ndarray, oracle: np.ndarray, seed: int, reps: int,
               confidence: float = CONFIDENCE) -> GapClosed:
    """``(mean best - mean policy) / (mean best - mean oracle)`` with a paired bootstrap CI.

    All three are ``(runs, episodes)`` cost matrices on the same episodes (the oracle from
    :func:`oracle_per_episode` of the same fixed-horizon table as ``best_fixed``). The
    oracle's horizon choice is held fixed under resampling. Resamples without headroom give
    ``nan`` and are left out of the interval (``nanpercentile``); with no headroom at all the
    share is ``nan``.
    """
    _check_bootstrap(seed, reps, confidence)
    mats = [_check_matrix("policy", scores), _check_matrix("best fixed", best_fixed), _check_matrix("oracle", oracle)]
    point = float(_gap_closed(*mats)[0])
    headroom = float(rlm.aggregate_mean(mats[1]) - rlm.aggregate_mean(mats[2]))
    if not headroom > 0:
        return GapClosed(float("nan"), (float("nan"), float("nan")), headroom, confidence)
    bs = PairedStratifiedBootstrap(*mats, seed=int(seed))
    draws = np.array([_gap_closed(*pos)[0] for pos, _ in bs.bootstrap(reps)])
    tail = 100 * (1 - confidence) / 2
    lo, hi = np.nanpercentile(draws, [tail, 100 - tail])
    return GapClosed(point, (float(lo), float(hi)), headroom, confidence)


# --------------------------------------------------------------------------- performance profile
def fraction_at_most(s: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """``[mean(s <= t) for t in taus]``: one sort and a binary search per threshold instead of a
    comparison of every score per threshold (the profile runs once per bootstrap draw). The
    count of scores ``<= t`` over their number is the same division as the mean of the booleans,
    so the fractions are the same bit for bit."""
    ordered = np.sort(np.ravel(s))
    return np.searchsorted(ordered, taus, side="right") / ordered.size


def performance_profile(scores: Mapping[str, np.ndarray], tau: np.ndarray, seed: int, reps: int,
                        confidence: float = CONFIDENCE) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Fraction of run x episode costs ``<= tau`` per policy, with stratified-bootstrap CIs.

    rliable's ``create_performance_profile`` with a ``cost <= tau`` profile (its default
    counts scores *above* tau, the higher-is-better reading).
    """
    _check_bootstrap(seed, reps, confidence)
    checked = {k: _check_matrix(k, v) for k, v in scores.items()}
    tau = np.asarray(tau, dtype=float)

    def at_most(s: np.ndarray, taus: np.ndarray) -> np.ndarray:
        return fraction_at_most(s, taus)

    with _seeded_global_rng(seed):
        return rly.create_performance_profile(checked, tau, custom_profile_func=at_most, task_bootstrap=True,
                                              reps=reps, confidence_interval_size=confidence)


def performance_profile_figure(scores: Mapping[str, np.ndarray], path: str | Path, seed: int, reps: int,
                               n_tau: int = 200, title: str = "", confidence: float = CONFIDENCE) -> Path:
    """Write the performance profiles of ``scores`` as a PNG (log cost axis); returns ``path``.

    The thresholds span the observed costs geometrically (``n_tau`` points), so a
    heavy tail (a stalled episode costs 100x a good one) stays readable.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    checked = {k: _check_matrix(k, v) for k, v in scores.items()}
    values = np.concatenate([s.ravel() for s in checked.values()])
    if values.min() <= 0:
        raise ValueError(f"performance profiles on a log axis need positive costs, the smallest is {values.min()}")
    tau = np.geomspace(float(values.min()) * 0.95, float(values.max()) * 1.05, n_tau)
    profiles, cis = performance_profile(checked, tau, seed, reps, confidence)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_utils.plot_performance_profiles(profiles, tau, performance_profile_cis=cis, ax=ax,
                                         xlabel=r"episode cost $\tau$", ylabel=r"fraction with cost $\leq \tau$",
                                         labelsize="large", ticklabelsize="medium")
    ax.set_xscale("log")
    ax.legend(loc="lower right", fontsize="small")
    if title:
        ax.set_title(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------- design choices
def ablation_comparisons(episodes: pd.DataFrame, defaults: Mapping[str, str], seed: int, reps: int,
                         confidence: float = CONFIDENCE) -> pd.DataFrame:
    """Every variant of the stage ``ablations`` against the default of its option, paired.

    ``episodes`` is the stage's episode table (``ablation``, ``variant``, ``N_fixed``,
    ``episode``, ``total``; optionally ``replicate``, the collection replicate of the value
    function, ``ablations.replicates``; -1 for the solver's one run); ``defaults`` maps an
    ablation to the variant ``params.yaml`` uses. A pair is one (horizon, episode) that both were
    scored on; each side is a ``(replicates, pairs)`` matrix, and the bootstrap resamples the
    pairs and, within each, the replicates of each side (:func:`paired_comparison`); without a
    ``replicate`` column (tables written before ``ablations.replicates``, e.g. in
    ``docs/evidence/``) each side has one run. One row per non-default variant: ``gain``
    (default's mean total minus the variant's: positive = the variant is cheaper), its CI,
    ``verdict``, ``pairs`` and the replicates of each side; ``gain_whole_lo`` / ``gain_whole_hi`` /
    ``verdict_whole_runs``: the same with whole replicates resampled; where both sides have the
    same replicates (replicate ``r`` of a variant and of the default learned from the same
    collection seed), replicate ``r`` of both is drawn together (:class:`PairedRunsBootstrap`,
    column ``paired_replicates``), else each side's independently (:class:`PairedWholeRunBootstrap`).
    """
    df = episodes.assign(variant=episodes.variant.astype(str))
    if "replicate" not in df.columns:
        df = df.assign(replicate=0)
    rows = []
    for ablation, group in df.groupby("ablation", sort=False):
        default = str(defaults.get(ablation))
        table = group.pivot_table(index=["N_fixed", "episode"], columns=["variant", "replicate"], values="total",
                                  aggfunc="mean")
        names = table.columns.get_level_values("variant")
        if default not in names:
            continue
        for variant in dict.fromkeys(names):
            if variant == default:
                continue
            both = pd.concat([table[variant], table[default]], axis=1, keys=["v", "d"]).dropna()
            if both.empty:
                continue
            x, ref = both["v"].to_numpy().T, both["d"].to_numpy().T  # (replicates, pairs)
            paired = list(both["v"].columns) == list(both["d"].columns) and x.shape[0] > 1
            cmp = paired_comparison(x, ref, seed=seed, reps=reps, confidence=confidence, paired_runs=paired)
            rows.append({"ablation": ablation, "variant": variant, "default": default, "pairs": len(both),
                         "variant_replicates": x.shape[0], "default_replicates": ref.shape[0],
                         "default_mean": float(ref.mean()), "variant_mean": float(x.mean()),
                         "gain": cmp.gain, "gain_lo": cmp.gain_ci[0], "gain_hi": cmp.gain_ci[1],
                         "verdict": cmp.verdict, "gain_whole_lo": cmp.gain_ci_whole_runs[0],
                         "gain_whole_hi": cmp.gain_ci_whole_runs[1], "verdict_whole_runs": cmp.verdict_whole_runs,
                         "paired_replicates": paired})
    return pd.DataFrame(rows, columns=["ablation", "variant", "default", "pairs", "variant_replicates",
                                       "default_replicates", "default_mean", "variant_mean", "gain", "gain_lo",
                                       "gain_hi", "verdict", "gain_whole_lo", "gain_whole_hi", "verdict_whole_runs",
                                       "paired_replicates"])
