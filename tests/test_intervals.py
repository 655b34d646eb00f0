"""Statistics of episode costs (ahmpc.analysis.intervals): known answers on synthetic data."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from rliable import metrics as rlm

from ahmpc.analysis import intervals as st

REPS = 300  # bootstrap resamples in these tests: enough for the properties checked, cheap


def _tidy(policy: str, scores: np.ndarray, vf: bool = True, N: int = -1) -> pd.DataFrame:
    """Episode rows of a ``(runs, episodes)`` matrix in the layout of ``reports/eval/*_episodes.csv``."""
    runs, episodes = scores.shape
    return pd.DataFrame([{"policy": policy, "kind": "fixed" if N > 0 else "rl", "N_fixed": N,
                          "seed": r if runs > 1 else -1, "vf": vf, "episode": e, "total": scores[r, e]}
                         for r in range(runs) for e in range(episodes)])


# ------------------------------------------------------------------------------ score matrices
def test_score_matrices_pivot_runs_by_episodes():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(3, 5)), rng.normal(size=(1, 5))
    frame = pd.concat([_tidy("RL", a), _tidy("N=10", b, vf=False, N=10)]).sample(frac=1.0, random_state=1)
    S = st.score_matrices(frame)
    assert set(S) == {"RL/vf", "N=10/novf"}
    np.testing.assert_array_equal(S["RL/vf"], a)
    np.testing.assert_array_equal(S["N=10/novf"], b)


def test_score_matrices_reject_holes_duplicates_and_missing_columns():
    frame = _tidy("RL", np.ones((2, 4)))
    with pytest.raises(ValueError, match="same episodes"):
        st.score_matrices(frame.drop(index=1))
    with pytest.raises(ValueError, match="duplicated"):
        st.score_matrices(pd.concat([frame, frame.iloc[:1]]))
    with pytest.raises(ValueError, match="lacks column.*'total'"):
        st.score_matrices(frame.drop(columns="total"))


# --------------------------------------------------------------------------- interval estimates
def test_interval_covers_known_mean_and_brackets_point():
    rng = np.random.default_rng(1)
    scores = rng.normal(loc=10.0, scale=2.0, size=(3, 60))
    row = st.interval_estimates({"p": scores}, seed=0, reps=REPS).iloc[0]
    assert row["mean"] == pytest.approx(scores.mean())
    assert row.iqm == pytest.approx(rlm.aggregate_iqm(scores))
    assert row.mean_lo < 10.0 < row.mean_hi
    assert row.mean_lo < row["mean"] < row.mean_hi and row.iqm_lo < row.iqm < row.iqm_hi
    assert (row.runs, row.episodes) == (3, 60)


def test_interval_coverage_near_nominal_over_repeated_draws():
    """120 independent data sets (exponential costs, mean 5, 40 episodes): about 95 % of the CIs cover 5.

    One call bootstraps all of them as separate 'policies', 100 resamples each (the least
    the module accepts, to keep the test cheap). The percentile bootstrap of a mean of 40
    skewed draws under-covers slightly (about 93 %); 120 draws give a binomial sd of 2.3 %,
    so the bounds are about 3.5 sd from that.
    """
    rng = np.random.default_rng(2)
    draws = {f"d{i}": rng.exponential(5.0, size=(1, 40)) for i in range(120)}
    table = st.interval_estimates(draws, seed=3, reps=100)
    coverage = float(((table.mean_lo < 5.0) & (5.0 < table.mean_hi)).mean())
    assert 0.85 <= coverage < 1.0


def test_bootstrap_is_seeded_and_leaves_global_rng_alone():
    scores = {"p": np.random.default_rng(4).normal(size=(2, 20))}
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a = st.interval_estimates(scores, seed=7, reps=REPS)
    after = np.random.get_state()[1]
    np.testing.assert_array_equal(before, after)
    pd.testing.assert_frame_equal(a, st.interval_estimates(scores, seed=7, reps=REPS))
    assert not a.equals(st.interval_estimates(scores, seed=8, reps=REPS))


@pytest.mark.parametrize("kwargs, match", [
    ({"seed": -1, "reps": REPS}, "seed"), ({"seed": 0, "reps": 10}, "reps"),
    ({"seed": 0, "reps": REPS, "confidence": 95}, "confidence"),
])
def test_bad_bootstrap_settings_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        st.interval_estimates({"p": np.ones((1, 5))}, **kwargs)


def test_non_finite_or_single_episode_scores_are_rejected():
    with pytest.raises(ValueError, match="'p'.*non-finite"):
        st.interval_estimates({"p": np.array([[1.0, np.nan]])}, seed=0, reps=REPS)
    with pytest.raises(ValueError, match="episodes >= 2"):
        st.interval_estimates({"p": np.ones((3, 1))}, seed=0, reps=REPS)


# ----------------------------------------------------------------------------- paired comparison
def test_probability_of_improvement_equals_rliable_with_ties_and_unequal_runs():
    rng = np.random.default_rng(5)
    x = rng.integers(0, 4, size=(5, 12)).astype(float)  # small integers: many ties
    y = rng.integers(0, 4, size=(3, 12)).astype(float)
    assert st.probability_of_improvement(x, y) == pytest.approx(rlm.probability_of_improvement(-x, -y))


def test_identical_policies_give_one_half_and_no_gain():
    scores = np.random.default_rng(6).gamma(2.0, 10.0, size=(3, 30))
    pc = st.paired_comparison(scores, scores.copy(), seed=0, reps=REPS)
    assert pc.probability_of_improvement == 0.5
    assert pc.gain == 0.0 and pc.verdict == "not distinguishable"
    assert pc.probability_of_improvement_ci[0] <= 0.5 <= pc.probability_of_improvement_ci[1]


def test_same_distribution_gives_about_one_half():
    rng = np.random.default_rng(7)
    x, y = rng.gamma(2.0, 10.0, size=(20, 40)), rng.gamma(2.0, 10.0, size=(20, 40))
    pc = st.paired_comparison(x, y, seed=0, reps=REPS)
    assert abs(pc.probability_of_improvement - 0.5) < 0.05
    lo, hi = pc.probability_of_improvement_ci
    assert lo < 0.5 < hi
    assert pc.gain_ci[0] < 0 < pc.gain_ci[1]


def test_clearly_cheaper_policy_has_probability_one_and_known_gain():
    rng = np.random.default_rng(8)
    ref = rng.normal(100.0, 5.0, size=(3, 25))
    x = ref[:1] - 40.0  # one deterministic run, 40 cheaper than every reference run
    pc = st.paired_comparison(x, ref, seed=0, reps=REPS)
    assert pc.probability_of_improvement == 1.0
    assert pc.gain == pytest.approx(ref.mean() - x.mean())
    assert pc.relative_gain == pytest.approx(pc.gain / ref.mean())
    np.testing.assert_allclose(pc.episode_gain, ref.mean(axis=0) - x[0])
    assert pc.gain_ci[0] > 0 and pc.verdict == "better"
    d = pc.as_dict()
    assert d["mean_gain"] == pc.gain and d["ci95"] == list(pc.gain_ci)


def test_constant_paired_difference_has_a_point_interval():
    """Every resample of episodes sees the same per-episode difference of 2."""
    ref = np.random.default_rng(9).normal(50.0, 10.0, size=(1, 15))
    pc = st.paired_comparison(ref + 2.0, ref, seed=0, reps=REPS)
    assert pc.gain == pytest.approx(-2.0)
    assert pc.gain_ci == pytest.approx((-2.0, -2.0))
    assert pc.verdict == "worse"


def test_whole_run_interval_keeps_a_run_effect_that_per_episode_draws_average_away():
    """Five runs, each shifted by its own constant in every episode (run effects -4 .. +7) and no
    other difference: per-episode run draws average the 5 shifts over 40 episodes, whole-run
    draws see only 5 of them, so the whole-run interval is several times wider, lies within the
    range of the shifts and, unlike the per-episode one, contains 0 (the shifts average 2 with an
    sd of 4.1: standard errors about 0.3 and 1.8). Same seed, same intervals."""
    ref = np.random.default_rng(12).gamma(2.0, 10.0, size=(1, 40))
    shifts = np.array([-4.0, 0.0, 2.0, 5.0, 7.0])  # gain of run r in every episode
    x = ref - shifts[:, None]
    pc = st.paired_comparison(x, ref, seed=3, reps=REPS)
    assert pc.gain == pytest.approx(shifts.mean())
    per_episode, whole = np.diff(pc.gain_ci)[0], np.diff(pc.gain_ci_whole_runs)[0]
    assert whole > 3 * per_episode
    assert shifts.min() <= pc.gain_ci_whole_runs[0] < shifts.mean() < pc.gain_ci_whole_runs[1] <= shifts.max()
    assert pc.verdict == "better" and pc.verdict_whole_runs == "not distinguishable"
    d = pc.as_dict()
    assert d["ci95_whole_runs"] == list(pc.gain_ci_whole_runs) and d["verdict_whole_runs"] == pc.verdict_whole_runs
    assert st.paired_comparison(x, ref, seed=3, reps=REPS).gain_ci_whole_runs == pc.gain_ci_whole_runs


def test_whole_run_interval_equals_the_episode_bootstrap_for_one_run_each():
    """With one run on each side there is nothing to draw but episodes: the per-episode, the
    whole-run and the paired-run intervals are all the percentile interval of the mean
    per-episode difference over episode resamples drawn from the bootstrap's seeded generator
    (one draw of the episodes per replication; a run index of one run consumes no draw),
    written out here by hand."""
    rng = np.random.default_rng(13)
    ref = rng.gamma(2.0, 10.0, size=(1, 30))
    x = ref + rng.normal(1.0, 2.0, size=(1, 30))
    pc = st.paired_comparison(x, ref, seed=5, reps=REPS)
    paired = st.paired_comparison(x, ref, seed=5, reps=REPS, paired_runs=True)
    draws = np.random.default_rng(5)
    diff = (ref - x)[0]
    gains = [diff[draws.integers(30, size=30)].mean() for _ in range(REPS)]
    by_hand = np.percentile(gains, [2.5, 97.5])
    for ci in (pc.gain_ci, pc.gain_ci_whole_runs, paired.gain_ci_whole_runs):
        np.testing.assert_allclose(ci, by_hand, rtol=1e-12)
    assert by_hand[0] < pc.gain < by_hand[1]


def test_paired_gain_coverage_near_nominal_over_repeated_draws():
    """100 data sets of paired episodes, policy = reference + N(1, 2) per episode: the true mean gain
    is -1, and about 95 % of the intervals (percentile bootstrap over 40 episodes, 100 resamples)
    cover it; the binomial sd of the rate is about 2.2 %."""
    rng = np.random.default_rng(11)
    covered = []
    for i in range(100):
        ref = rng.gamma(2.0, 10.0, size=(1, 40))
        x = ref + rng.normal(1.0, 2.0, size=(1, 40))
        lo, hi = st.paired_comparison(x, ref, seed=i, reps=100).gain_ci
        covered.append(lo < -1.0 < hi)
    assert 0.85 <= np.mean(covered) < 1.0


def test_paired_needs_common_episodes():
    with pytest.raises(ValueError, match="same"):
        st.paired_comparison(np.ones((1, 5)), np.ones((1, 6)), seed=0, reps=REPS)


# --------------------------------------------------------------------------------------- headroom
def _fixed_table() -> pd.DataFrame:
    """Three horizons, four episodes, two runs each. Per-episode run means:

    ep   N=5   N=10  N=20
    0    10    4     6      -> 10
    1    3     5     5      -> 5
    2    7     7     9      -> 5 (tie with 10: the shorter)
    3    9     8     1      -> 20
    Run 0 of N=20 on episode 0 is 1 (run mean 6): a per-run minimum would pick N=20 there.
    """
    means = {5: [10, 3, 7, 9], 10: [4, 5, 7, 8], 20: [6, 5, 9, 1]}
    spread = {5: [0, 0, 0, 0], 10: [1, 1, 1, 1], 20: [5, 0, 2, 0.5]}
    rows = []
    for N, m in means.items():
        for e, value in enumerate(m):
            for r, sign in enumerate((-1, 1)):
                rows.append({"policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": r, "vf": True,
                             "episode": e, "total": value + sign * spread[N][e]})
    return pd.DataFrame(rows)


def test_oracle_picks_cheapest_horizon_per_episode_on_run_means():
    fixed = _fixed_table()
    oracle = st.oracle_per_episode(fixed)
    chosen = oracle.groupby("episode").N_fixed.first().tolist()
    assert chosen == [10, 5, 5, 20]
    S = st.score_matrices(oracle)
    np.testing.assert_allclose(S["oracle/vf"].mean(axis=0), [4, 3, 7, 1])
    assert S["oracle/vf"].shape == (2, 4)
    assert (oracle.policy == "oracle").all() and oracle.vf.all()


def test_best_fixed_horizon_is_lowest_mean():
    # means over episodes: N=5 7.25, N=10 6.0, N=20 5.25
    assert st.best_fixed_horizon(_fixed_table()) == 20


def test_oracle_rejects_picks_with_different_run_counts():
    fixed = _fixed_table()
    fixed = fixed[~((fixed.N_fixed == 20) & (fixed.seed == 1))]  # N=20 (picked for episode 3) keeps one run
    with pytest.raises(ValueError, match="different numbers of runs"):
        st.oracle_per_episode(fixed)


def test_oracle_rejects_mixed_value_function_settings():
    fixed = _fixed_table()
    mixed = pd.concat([fixed, fixed.assign(vf=False)])
    with pytest.raises(ValueError, match="vf=True and vf=False"):
        st.oracle_per_episode(mixed)


def test_gap_closed_known_shares():
    fixed = _fixed_table()
    S = st.score_matrices(fixed)
    oracle = st.score_matrices(st.oracle_per_episode(fixed))["oracle/vf"]
    best = S["N=20/vf"]
    at_oracle = st.gap_closed(oracle, best, oracle, seed=0, reps=REPS)
    assert at_oracle.share == pytest.approx(1.0)
    assert at_oracle.headroom == pytest.approx(best.mean() - oracle.mean())
    at_best = st.gap_closed(best, best, oracle, seed=0, reps=REPS)
    assert at_best.share == pytest.approx(0.0)
    half = st.gap_closed((best + oracle) / 2, best, oracle, seed=0, reps=REPS)
    assert half.share == pytest.approx(0.5)
    assert half.ci[0] <= 0.5 <= half.ci[1]
    none = st.gap_closed(best, best, best, seed=0, reps=REPS)
    assert np.isnan(none.share) and none.headroom == 0.0


# ------------------------------------------------------------------------------ performance profile
def test_performance_profile_counts_costs_at_most_tau():
    scores = {"p": np.array([[1.0, 2.0, 3.0, 4.0]])}
    profile, ci = st.performance_profile(scores, np.array([0.5, 2.5, 4.0]), seed=0, reps=REPS)
    np.testing.assert_allclose(profile["p"], [0.0, 0.5, 1.0])
    assert ci["p"].shape == (2, 3)


def test_fraction_at_most_is_the_mean_of_the_comparisons_bit_for_bit():
    rng = np.random.default_rng(11)
    for shape in [(1, 7), (3, 40), (5, 641)]:
        s = np.round(rng.gamma(2.0, 10.0, size=shape), 1)  # ties, and thresholds equal to scores
        taus = np.concatenate([np.geomspace(s.min() * 0.95, s.max() * 1.05, 50), s.ravel()[:10], [0.0, np.inf]])
        want = np.array([np.mean(s <= t) for t in taus])
        assert np.array_equal(st.fraction_at_most(s, taus), want)


def test_performance_profile_figure_writes_png(tmp_path):
    rng = np.random.default_rng(10)
    scores = {"RL/vf": rng.gamma(2.0, 10.0, size=(3, 12)), "N=10/vf": rng.gamma(2.0, 12.0, size=(1, 12))}
    path = st.performance_profile_figure(scores, tmp_path / "fig" / "profile.png", seed=0, reps=REPS, title="t")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="positive costs"):
        st.performance_profile_figure({"p": np.array([[0.0, 1.0]])}, tmp_path / "x.png", seed=0, reps=REPS)


def test_ablation_comparisons_find_a_known_better_variant_and_no_difference_where_there_is_none():
    rng = np.random.default_rng(3)
    rows = []
    for N in (5, 10):
        for ep in range(20):
            base = rng.uniform(10, 30)  # the episode's difficulty, shared by every variant (paired)
            noise = rng.normal(0, 0.5, size=3)
            for variant, total in (("joint", base + noise[0]), ("offline", base - 5 + noise[1]),
                                   ("twin", base + noise[2])):
                rows.append({"ablation": "fit_mode", "variant": variant, "N_fixed": N, "episode": ep, "total": total})
    out = st.ablation_comparisons(pd.DataFrame(rows), {"fit_mode": "joint"}, seed=0, reps=2000)
    by = out.set_index("variant")
    assert set(by.index) == {"offline", "twin"} and (by.pairs == 40).all()
    assert by.loc["offline", "verdict"] == "better"
    assert by.loc["offline", "gain_lo"] < 5 < by.loc["offline", "gain_hi"]
    assert by.loc["twin", "verdict"] == "not distinguishable"
    assert by.loc["twin", "gain_lo"] < 0 < by.loc["twin", "gain_hi"]


def test_ablation_comparisons_with_replicates_see_the_collection_spread():
    """A variant better by 5 in one collection replicate and worse by 5 in another is not better,
    although each replicate alone is distinguishable; one consistently better by 5 is."""
    rng = np.random.default_rng(4)
    rows = []
    for N in (5, 10):
        for ep in range(20):
            base = rng.uniform(10, 30)
            for r, shift in enumerate((-5.0, 5.0, 0.0)):
                for variant, total in (("joint", base), ("offline", base - 5), ("lucky", base + shift)):
                    rows.append({"ablation": "fit_mode", "variant": variant, "N_fixed": N, "episode": ep,
                                 "replicate": r, "total": total + rng.normal(0, 0.5)})
    df = pd.DataFrame(rows)
    by = st.ablation_comparisons(df, {"fit_mode": "joint"}, seed=0, reps=2000).set_index("variant")
    assert (by.pairs == 40).all() and (by.variant_replicates == 3).all() and (by.default_replicates == 3).all()
    assert by.loc["offline", "verdict"] == "better" and by.loc["offline", "gain_lo"] < 5 < by.loc["offline", "gain_hi"]
    assert by.loc["lucky", "verdict"] == "not distinguishable"
    # the consistent variant stays better with whole replicates drawn (no replicate effect: about as wide)
    assert by.loc["offline", "verdict_whole_runs"] == "better"
    assert by.loc["offline", "gain_whole_lo"] <= by.loc["offline", "gain_lo"] + 0.05
    assert by.loc["lucky", "verdict_whole_runs"] == "not distinguishable"
    # replicate 0 alone (one value function per configuration, as the stage learns them): "better"
    alone = st.ablation_comparisons(df[df.replicate == 0].drop(columns="replicate"), {"fit_mode": "joint"},
                                    seed=0, reps=2000).set_index("variant")
    assert alone.loc["lucky", "verdict"] == "better" and (alone.variant_replicates == 1).all()


def test_paired_replicates_cancel_a_seed_effect_both_sides_share():
    """Replicate r of a variant and of the default share a collection seed whose effect (-30, 0,
    +40 in every episode) both sides carry; the variant is cheaper by 1 everywhere. Drawing each
    side's replicates independently mixes the seed effects into the gain (interval wide, contains
    0); drawing replicate r of both together cancels them (interval around 1, excludes 0).
    Replicates that differ between the sides are not paired."""
    rng = np.random.default_rng(21)
    seed_effect = np.array([-30.0, 0.0, 40.0])
    ref = rng.uniform(50, 80, size=(1, 30)) + seed_effect[:, None] + rng.normal(0, 0.3, size=(3, 30))
    x = ref - 1.0 + rng.normal(0, 0.3, size=(3, 30))
    unpaired = st.paired_comparison(x, ref, seed=2, reps=REPS)
    paired = st.paired_comparison(x, ref, seed=2, reps=REPS, paired_runs=True)
    assert paired.gain == unpaired.gain == pytest.approx(float((ref - x).mean()))
    assert unpaired.gain_ci_whole_runs[0] < 0 < unpaired.gain_ci_whole_runs[1]
    assert 0.5 < paired.gain_ci_whole_runs[0] < 1.0 < paired.gain_ci_whole_runs[1] < 1.5
    assert paired.verdict_whole_runs == "better" and paired.paired_runs and not unpaired.paired_runs
    with pytest.raises(ValueError, match="same number of runs"):
        st.paired_comparison(x[:2], ref, seed=2, reps=REPS, paired_runs=True)
    rows = [{"ablation": "polyak", "variant": v, "N_fixed": 5, "episode": e, "replicate": r, "total": m[r, e]}
            for v, m in (("0.5", ref), ("1.0", x)) for r in range(3) for e in range(30)]
    rows += [{"ablation": "structure", "variant": v, "N_fixed": 5, "episode": e, "replicate": r, "total": m[r, e]}
             for v, m, runs in (("diagonal", ref, 3), ("full", x, 2)) for r in range(runs) for e in range(30)]
    by = st.ablation_comparisons(pd.DataFrame(rows), {"polyak": "0.5", "structure": "diagonal"}, seed=2,
                                 reps=REPS).set_index("ablation")
    assert bool(by.loc["polyak", "paired_replicates"]) and by.loc["polyak", "verdict_whole_runs"] == "better"
    assert not bool(by.loc["structure", "paired_replicates"])


# ------------------------------------------------------------------- the import patch of rliable
def test_arch_still_needs_the_patch_under_the_pinned_pandas():
    """Without :mod:`ahmpc.analysis.rliable_import`, ``arch`` (rliable's dependency) does not
    import under the pinned pandas; once a release fixes that, this fails and the patch can go."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", "import arch"], capture_output=True, text=True)
    assert out.returncode != 0 and "TypeError" in out.stderr and "deprecate_kwarg" in out.stderr, out.stderr[-2000:]


def test_the_patch_takes_the_pre3_call_and_is_undone():
    import warnings

    import pandas.util._decorators as decorators

    from ahmpc.analysis.rliable_import import accepting_pre3_calls, import_library

    @accepting_pre3_calls(decorators.deprecate_kwarg)("old", "new")  # the call arch 7.2.0 makes
    def f(new=0):
        return new

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert f(old=3) == 3 and f(new=4) == 4
    assert [w.category for w in caught] == [FutureWarning]  # once, for the old keyword
    before = decorators.deprecate_kwarg
    assert import_library() is st.rly and st.rly.__name__ == "rliable.library"
    assert decorators.deprecate_kwarg is before  # restored after the import


@pytest.mark.parametrize("shape", [(1, 2), (3, 7), (5, 50), (3, 20), (4, 4), (2, 101)])
def test_iqm_is_rliables_bit_for_bit(shape):
    """The bootstrap's IQM equals rliable's ``aggregate_iqm`` exactly, ties and signs included."""
    rng = np.random.default_rng(sum(shape))
    for scores in (rng.normal(100, 30, size=shape), rng.integers(0, 5, size=shape).astype(float),
                   np.round(rng.lognormal(2, 1.5, size=shape), 2) * rng.choice([-1, 1], size=shape)):
        assert st.iqm(scores) == rlm.aggregate_iqm(scores)
    # a known answer: the middle half of 1..8 is 3..6
    assert st.iqm(np.arange(8.0, 0.0, -1.0).reshape(2, 4)) == 4.5
