"""The evaluation protocol wired into the pipeline: replicate seeds, the rollout charging every
horizon a solving policy tries, resumable evaluation jobs, the report's protocol numbers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahmpc.agents.baselines import IterativeDeepening
from ahmpc.analysis import metrics
from ahmpc.config import StatisticsConfig
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.mpc import make_mpc
from ahmpc.rollout import records
from ahmpc.rollout.evaluate import evaluate_policy
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import KeptJobs
from ahmpc.seeding import replicate_seed
from ahmpc.stages.evaluate_baselines import choose_vf_horizon
from ahmpc.value_function import QuadraticValueFunction


def test_replicate_zero_is_the_root_seed_and_the_others_differ():
    assert replicate_seed(1000, 0) == 1000  # today's collection is replicate 0
    seeds = [replicate_seed(1000, r) for r in range(5)]
    assert len(set(seeds)) == 5
    assert seeds == [replicate_seed(1000, r) for r in range(5)]  # deterministic
    assert replicate_seed(1001, 1) != replicate_seed(1000, 1)
    with pytest.raises(ValueError, match="replicate must be >= 0"):
        replicate_seed(1000, -1)


def test_iterative_deepening_is_charged_for_every_horizon_it_tries(cfg):
    """Known answer: the grid is tried in order, so a step that tried k horizons costs
    lambda_N * (sum of the first k grid horizons), and the total moves by the same amount."""
    import dataclasses

    small = dataclasses.replace(cfg, cart_pendulum=dataclasses.replace(cfg.cart_pendulum, max_steps=8))
    mpc = make_mpc(small, "cart_pendulum")
    rng = np.random.default_rng(0)
    B = rng.normal(size=(mpc.model.nz, mpc.model.nz))
    env = make_horizon_env(small, "cart_pendulum", mpc=mpc,
                           terminal_cost=QuadraticValueFunction(P=B @ B.T, q=np.zeros(mpc.model.nz), c=0.0))
    grid = (3, 6, 12)
    episode = env.plant.sample_episode(np.random.default_rng(1))
    steps, eps = evaluate_policy(env, IterativeDeepening(env, grid, alpha=0.9), [episode], {"policy": "ID"})
    lam = env.cost.lambda_N
    assert steps.horizons_tried.between(1, len(grid)).all()
    expected = lam * steps.horizons_tried.map(lambda k: sum(grid[:k]))
    np.testing.assert_allclose(steps.cost_computation, expected)
    assert steps.N.tolist() == [grid[k - 1] for k in steps.horizons_tried]  # the last tried is the one applied
    np.testing.assert_allclose(steps.cost_total, steps.cost_performance + steps.cost_constraint + steps.cost_computation)
    assert eps.computation.iloc[0] == pytest.approx(expected.sum())


def test_choice_of_iterative_deepenings_value_function():
    val = pd.DataFrame({"vf_N": [5, 5, 10, 10, 20, 20], "total": [3.0, 1.0, 2.0, 2.0, 2.5, 1.5]})
    assert choose_vf_horizon(val) == (5, {5: 2.0, 10: 2.0, 20: 2.0})  # a three-way tie: the shortest
    val.loc[val.vf_N == 10, "total"] = 1.0
    assert choose_vf_horizon(val)[0] == 10


def _fake_job(name: str, value: float, log: str):
    """A job that notes its run in ``log`` (jobs run in worker processes, so a list in this
    process would not see them)."""
    with open(log, "a") as f:
        f.write(name + "\n")
    steps = pd.DataFrame({"t": [0, 1], "cost_total": [value, value], "name": [name, name], "set": ["test", "validation"]})
    eps = pd.DataFrame({"policy": [name], "kind": ["fixed"], "episode": [0], "total": [2 * value]})
    return (steps, eps), {f"{name}.rrd": name.encode()}


def test_kept_jobs_resume_without_rerunning_and_write_in_job_order(tmp_path):
    rec = records.Records(tmp_path / "root")
    log = tmp_path / "calls.txt"
    log.touch()
    stamp = "stamp-1"
    groups = {"cart_pendulum": [("a/x", ("a_x", 1.0, str(log))), ("b", ("b", 2.0, str(log)))]}
    first = KeptJobs(rec, "fixed", groups, stamp)
    first.run({"cart_pendulum": groups["cart_pendulum"][:1]}, _fake_job, 1, "test", "process")
    assert log.read_text().split() == ["a_x"] and first.partials["cart_pendulum"].done("a/x")  # a nested job name
    # a new run of the stage (same stamp) keeps the finished job and runs only the other
    again = KeptJobs(rec, "fixed", groups, stamp)
    tables = again.run(groups, _fake_job, 1, "test", "process")
    assert log.read_text().split() == ["a_x", "b"]
    assert tables["cart_pendulum"].policy.tolist() == ["a_x", "b"]
    out = again.write()["cart_pendulum"]
    assert out.total.tolist() == [2.0, 4.0]
    assert pd.read_csv(rec.episodes("cart_pendulum", "fixed")).policy.tolist() == ["a_x", "b"]
    assert sorted(p.name for p in rec.recordings("cart_pendulum", "fixed").iterdir()) == ["a_x.rrd", "b.rrd"]
    assert not again.partials["cart_pendulum"].path.exists()
    # every set's step rows in the scratch, the analysed sets' in git
    assert pd.read_parquet(rec.all_steps("cart_pendulum", "fixed")).name.tolist() == ["a_x", "a_x", "b", "b"]
    kept = pd.read_parquet(rec.steps("cart_pendulum", "fixed"))
    assert kept.name.tolist() == ["a_x", "b"] and set(kept["set"]) == {"test"}
    # another stamp (config, inputs or code changed) starts over
    log.write_text("")
    KeptJobs(rec, "fixed", groups, "stamp-2").run(groups, _fake_job, 1, "test", "process")
    assert log.read_text().split() == ["a_x", "b"]


def test_kept_jobs_start_the_first_ones_first_and_write_in_listed_order(tmp_path):
    """One worker runs jobs in the order they are started: the ``first`` ones (in their listed
    order), then the rest; the tables and files are in the listed order all the same."""
    rec = records.Records(tmp_path / "root")
    log = tmp_path / "calls.txt"
    log.touch()
    names = ["a", "long_1", "b", "long_2", "c"]
    groups = {"cart_pendulum": [(n, (n, float(i), str(log))) for i, n in enumerate(names)]}
    kept = KeptJobs(rec, "fixed", groups, "stamp")
    tables = kept.run(groups, _fake_job, 1, "test", "process", first=lambda name: name.startswith("long"))
    assert log.read_text().split() == ["long_1", "long_2", "a", "b", "c"]
    assert tables["cart_pendulum"].policy.tolist() == names
    assert kept.write()["cart_pendulum"].policy.tolist() == names
    assert pd.read_parquet(rec.all_steps("cart_pendulum", "fixed")).name.tolist() == [n for n in names for _ in (0, 1)]


# ------------------------------------------------------------------ the protocol's numbers
HORIZONS = (5, 10)


def _rows(episode_set: str, n_episodes: int, rng: np.random.Generator) -> list[dict]:
    """Fixed horizons (3 replicates with VF, one run without), RL (5 seeds), the baselines (3
    replicates): costs 10 + episode difficulty, N=10 cheaper by 2, RL cheaper than N=10 by 1,
    small run noise; the no-VF runs dearer by 3. Headroom (3 replicates): the best value-function
    pair cheaper than N=10 by 0.5, the rollout bound by 1.5."""
    rows = []
    difficulty = rng.gamma(2.0, 5.0, size=n_episodes)

    def add(labels, base, runs, run_key):
        for r in runs:
            for e in range(n_episodes):
                rows.append({**labels, run_key: r, "episode": e,
                             "total": 10 + difficulty[e] + base + 0.01 * rng.normal()})

    for N in HORIZONS:
        for vf in (True, False):
            labels = {**records.fixed_labels(N, 0, episode_set), "vf": vf}
            add(labels, (2.0 if N == 5 else 0.0) + (0 if vf else 3.0), range(3) if vf else [-1], "replicate")
    for vf in (True, False):
        add({**records.rl_labels(0, episode_set), "vf": vf}, -1.0 + (0 if vf else 3.0), range(5), "seed")
    for name, base in ((records.ITERATIVE_DEEPENING, 0.5), (records.SUPERVISED, 1.0)):
        add({**records.baseline_labels(name, 10, 0, episode_set), "vf": True}, base, range(3), "replicate")
    for name, base in ((records.BEST_VF_PAIR, -0.5), (records.ROLLOUT, -1.5)):
        add({**records.headroom_labels(name, 10, 5, 0, episode_set), "vf": True}, base, range(3), "replicate")
    return rows


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("protocol")
    rec = records.Records(root)
    rng = np.random.default_rng(7)
    rows = _rows("validation", 20, rng) + _rows("test", 10, rng) + _rows("evaluation", 50, rng)
    frame = pd.DataFrame(rows)
    for kind in ("fixed", "rl", "baselines", "headroom"):
        path = rec.episodes("cart_pendulum", kind)
        path.parent.mkdir(parents=True, exist_ok=True)
        frame[frame.kind == kind].to_csv(path, index=False)
    return root


STATS = StatisticsConfig(seed=3, reps=400, confidence=0.95)


def test_protocol_numbers_have_known_answers(project):
    pr = metrics.protocol(project, "cart_pendulum", STATS)
    m = metrics.clean(metrics.protocol_metrics(pr, STATS))
    assert (m["evaluation_episodes"], m["vf_replicates"], m["sac_seeds"]) == (50, 3, 5)
    assert m["best_fixed_horizon_validation"] == 10
    va = records.load_episodes(project, "cart_pendulum", kinds=("fixed",), episode_set="validation")
    va = va[va.vf]
    assert m["fixed_means_validation"] == pytest.approx({str(N): v for N, v in va.groupby("N_fixed").total.mean().items()})
    assert m["fixed_means_validation"]["5"] - m["fixed_means_validation"]["10"] == pytest.approx(2.0, abs=0.01)
    ev = records.load_episodes(project, "cart_pendulum", kinds=("fixed", "rl"), episode_set="evaluation")
    mean = lambda d: d.groupby("episode").total.mean().mean()  # noqa: E731
    rl, best = ev[(ev.policy == "RL") & ev.vf], ev[(ev.policy == "N=10") & ev.vf]
    gain = m["rl_vs_best_fixed"]
    assert gain["mean_gain"] == pytest.approx(mean(best) - mean(rl))  # the paired point estimate
    assert gain["mean_gain"] == pytest.approx(1.0, abs=0.01)  # RL is built 1 cheaper
    lo, hi = gain["ci95"]
    assert lo < gain["mean_gain"] < hi and lo > 0  # a difference of 1 with noise 0.01: clearly better
    assert gain["verdict"] == "better" and gain["probability_of_improvement"] > 0.99
    # every seed is 1 cheaper: drawing whole seeds changes nothing of the verdict
    wlo, whi = gain["ci95_whole_runs"]
    assert 0 < wlo < gain["mean_gain"] < whi and gain["verdict_whole_runs"] == "better"
    # the oracle: per episode the cheaper horizon (always N=10 here), so it is N=10 itself
    oracle = m["baselines"]["oracle_per_episode"]
    assert oracle["mean"] == pytest.approx(mean(best))
    assert oracle["ci95"][0] <= oracle["mean"] <= oracle["ci95"][1]
    for name, base in (("iterative_deepening", 0.5), ("supervised", 1.0)):
        b = m["baselines"][name]
        assert b["mean"] == pytest.approx(mean(best) + base, abs=0.01)
        assert b["ci95"][0] < b["mean"] < b["ci95"][1]
    for name, base in (("best_vf_pair", -0.5), ("rollout", -1.5)):
        assert m["baselines"][name]["mean"] == pytest.approx(mean(best) + base, abs=0.01)
        assert m["baselines"][name]["vs_best_fixed"]["verdict"] == "better"
    # RL (1 cheaper than N=10) against the other references: 0.5 cheaper than the pair, 1.5 than ID
    assert m["rl_vs_best_vf_pair"]["mean_gain"] == pytest.approx(0.5, abs=0.01)
    assert m["rl_vs_iterative_deepening"]["mean_gain"] == pytest.approx(1.5, abs=0.01)
    # of the rollout's headroom of 1.5 over N=10, RL closes 1 / 1.5
    assert m["rollout_headroom_closed"]["gap_closed"] == pytest.approx(1 / 1.5, abs=0.01)
    assert m["rollout_headroom_closed"]["headroom"] == pytest.approx(1.5, abs=0.01)
    assert m["gap_closed"]["gap_closed"] is None  # no headroom: the best fixed horizon is the oracle
    assert m["vf_effect"]["N=5"]["mean_gain"] == pytest.approx(3.0, abs=0.01)
    json.dumps(m, allow_nan=False)  # plain JSON


def test_protocol_of_a_study_without_rl_or_baselines_yet(project, tmp_path):
    """Before the RL and baseline stages have run, the protocol has the fixed horizons' part: the
    same choice on validation, the same oracle comparison and value-function effects as the
    complete study; no RL comparison, and metrics.json refuses it (every key or none)."""
    import shutil

    full = metrics.protocol(project, "cart_pendulum", STATS)
    root = tmp_path / "partial"
    shutil.copytree(project, root)
    rec = records.Records(root)
    rec.episodes("cart_pendulum", "headroom").unlink()
    assert not metrics.protocol(root, "cart_pendulum", STATS).complete
    rec.episodes("cart_pendulum", "baselines").unlink()
    no_baselines = metrics.protocol(root, "cart_pendulum", STATS)
    assert no_baselines.rl.as_dict() == full.rl.as_dict() and not no_baselines.complete
    assert set(no_baselines.baselines_vs_best) == {"oracle"}
    rec.episodes("cart_pendulum", "rl").unlink()
    pr = metrics.protocol(root, "cart_pendulum", STATS)
    assert pr.rl is None and pr.gap is None and not pr.complete and full.complete
    assert pr.best_N == full.best_N == 10 and pr.validation_means == full.validation_means
    assert pr.baselines_vs_best["oracle"].as_dict() == full.baselines_vs_best["oracle"].as_dict()
    assert pr.vf_effect["N=5"].as_dict() == full.vf_effect["N=5"].as_dict()
    assert not any(k.startswith("RL/") for k in pr.scores)
    with pytest.raises(ValueError, match="without RL or baseline records"):
        metrics.protocol_metrics(pr, STATS)


def test_results_page_states_the_set_and_the_verdict(project):
    from ahmpc.analysis.markdown import fmt, interval_table, protocol_section

    pr = metrics.protocol(project, "cart_pendulum", STATS)
    text = "\n".join(protocol_section({"cart_pendulum": pr}, STATS.confidence))
    assert "**evaluation** set" in text and "**validation** set" in text
    assert "| RL beats the best fixed horizon (with value function) | yes (about 4 % / 8 %) | Cart-pendulum | confirmed |" in text
    lo, hi = pr.rl.gain_ci_whole_runs
    assert f"whole runs resampled [{fmt(lo)}, {fmt(hi)}], confirmed" in text
    assert "; whole runs resampled: the same |" in text  # the value function's verdicts per policy
    # the headroom in units and as a share of the best fixed horizon's cost; RL's difference signed in words
    best = float(pr.scores["N=10/vf"].mean())
    assert f"less than the best fixed horizon N=10 (0 % of its {fmt(best)})" in text
    assert pr.rl.gain > 0 and f"RL costing {fmt(pr.rl.gain)} less than N=10." in text
    roll, share = pr.baselines_vs_best["rollout"], pr.rollout_gap
    assert f"improvement over N=10 (privileged: it simulates the plant) gains {fmt(roll.gain)}" in text
    from ahmpc.analysis.markdown import pct

    assert f"gains {fmt(roll.gain)} [{fmt(roll.gain_ci[0])}, {fmt(roll.gain_ci[1])}]; RL closes {pct(100 * share.share)}" in text
    table = interval_table(pr)
    assert "| oracle | yes |" in table and "| oracle | no |" in table
    assert "**N=10** (best on validation)" in table


def test_oracle_rows_of_the_test_table_pick_the_cheapest_horizon_per_episode():
    eps = pd.DataFrame([{**records.fixed_labels(N, r), "vf": True, "episode": e, "total": float(t), "violation": False}
                        for N, r, e, t in [(5, 0, 0, 1), (5, 1, 0, 3), (10, 0, 0, 2.5), (10, 1, 0, 2.5),
                                           (5, 0, 1, 9), (5, 1, 1, 9), (10, 0, 1, 4), (10, 1, 1, 6)]])
    out = metrics.with_oracle(eps)
    oracle = out[out.policy == records.ORACLE]
    # episode 0: N=5 (mean 2) beats N=10 (2.5); episode 1: N=10 (5) beats N=5 (9); both replicates kept
    assert sorted(map(tuple, oracle[["episode", "N_fixed", "replicate"]].to_numpy().tolist())) == [
        (0, 5, 0), (0, 5, 1), (1, 10, 0), (1, 10, 1)]
    assert oracle.total.mean() == pytest.approx((1 + 3 + 4 + 6) / 4)


@pytest.mark.parametrize("recipe, says", [
    ({"learner_action": "residual", "learner_hold": "10"},
     "Recipe by the rule: `learner.action: residual`, `learner.hold: 10`. Each was screened alone against the "
     "defaults; these 2 run together in the trained policy without a screen of the combination."),
    ({"learner_action": "residual"}, "Recipe by the rule: `learner.action: residual`."),
    ({}, "Recipe by the rule: the defaults (no variant's gain is above 0 at 95 %)."),
])
def test_learner_options_section_names_the_recipe_and_an_unscreened_combination(recipe, says):
    from ahmpc.analysis.markdown import learner_ablations_section

    defaults = {"learner_action": "absolute", "learner_hold": "1"}
    la = {"episode_set": "validation", "seeds": [0, 1, 2], "defaults": defaults, "recipe": {**defaults, **recipe},
          "means": [{"ablation": "learner_action", "variant": "absolute", "mean": 10.0, "mean_lo": 9.0, "mean_hi": 11.0},
                    {"ablation": "learner_action", "variant": "residual", "mean": 8.0, "mean_lo": 7.0, "mean_hi": 9.0}],
          "comparisons": [{"ablation": "learner_action", "variant": "residual", "gain": 2.0, "gain_lo": 1.0,
                           "gain_hi": 3.0, "verdict": "better"}]}
    text = "\n".join(learner_ablations_section({"cart_pendulum": {"learner_ablations": la}}, 0.95))
    assert says in text
    assert "| Action: absolute horizon, residual around N*, or categorical on the grid | `residual` | 8.00 [7.00, 9.00] | 2.00 [1.00, 3.00] | better |" in text
    assert text.count("without a screen of the combination") == (len(recipe) > 1)



def test_a_system_of_the_report_computed_in_a_worker_is_the_same(project, tmp_path):
    """The stage ``report`` computes each part in a worker process of the pool: a system's metrics,
    protocol (bootstrap intervals) included, are byte for byte the ones computed in this process."""
    import shutil

    import yaml

    from ahmpc.analysis.report import report_part
    from ahmpc.config import load_config
    from ahmpc.runtime.pool import run_pool

    root = tmp_path / "root"
    shutil.copytree(project, root)
    rec = records.Records(root)
    for kind in ("fixed", "rl", "baselines", "headroom"):  # every episode column
        eps = pd.read_csv(rec.episodes("cart_pendulum", kind))
        eps.assign(**{c: 0 for c in records.EPISODE_COLUMNS if c not in eps}).assign(
            performance=eps.total, steps=100, mean_N=10.0, mean_solve_time_ms=1.0, violation=False,
            goal_reached=False).to_csv(rec.episodes("cart_pendulum", kind), index=False)
    rec.training_curve("cart_pendulum").parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame({"step": [0, 100, 200] * 2, "seed": [0] * 3 + [1] * 3,
                  "total": [12.0, 10.0, 10.1, 13.0, 11.0, 10.9]}).to_csv(rec.training_curve("cart_pendulum"), index=False)
    raw = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
    raw["statistics"] = {"seed": STATS.seed, "reps": STATS.reps, "confidence": STATS.confidence}
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    cfg = load_config(params)
    here = report_part(root, cfg, "protocol", "cart_pendulum")
    (there,) = run_pool(report_part, [(root, cfg, "protocol", "cart_pendulum")], 1, "report")
    assert "protocol_not_computed" not in here[0] and here[2] is not None and "rl" in here[0]
    dump = lambda m: json.dumps(metrics.clean(m), indent=1, allow_nan=False)  # noqa: E731 - as report writes it
    assert dump(there[0]) == dump(here[0])
    assert there[1].equals(here[1]) and there[2].table.equals(here[2].table)


def test_a_jobs_missing_input_leaves_the_pool_as_the_users_error(tmp_path):
    """A pool job's :class:`~ahmpc.errors.UserError` is raised as it is (the user's one line,
    exit status 2), not wrapped as a failed job."""
    from ahmpc.analysis.report import report_part
    from ahmpc.config import load_config
    from ahmpc.errors import MissingInput
    from ahmpc.runtime.pool import run_pool

    cfg = load_config(Path(__file__).resolve().parents[1] / "params.yaml")
    with pytest.raises(MissingInput, match=r"cart_pendulum_fixed_episodes\.csv not found") as exc:
        run_pool(report_part, [(tmp_path, cfg, "protocol", "cart_pendulum")], 1, "report")
    assert "job 1 of 1" not in str(exc.value)
