"""Report metrics on hand-made records with known numbers, and the figures stage on tiny data."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahmpc.analysis import markdown, report as rep, statistics
from ahmpc.config import load_config
from ahmpc.rollout import records

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"

# mean total per (policy, vf): episodes of a fixed horizon, and per seed for RL
FIXED = {  # N: (with vf [ep0, ep1], without vf [ep0, ep1])
    5: ([10.0, 12.0], [20.0, 24.0]),   # 11 vs 22 -> +50 %
    10: ([8.0, 10.0], [9.0, 11.0]),    # 9 vs 10 -> +10 %
    20: ([9.0, 11.0], [10.0, 10.0]),   # 10 vs 10 -> 0 %
}
RL_TOTALS = {  # seed: (with vf, without vf)
    0: ([7.0, 7.0], [8.0, 8.0]),       # seed means 7 / 8
    1: ([8.0, 10.0], [9.0, 11.0]),     # seed means 9 / 10  -> RL 8 (std sqrt 2) vs 9 -> +11.1 %
}
CURVE_MEAN = {0: 100.0, 100: 50.0, 200: 20.0, 300: 10.4, 400: 9.6}  # final 10 -> converged at 300


def _episode_rows(system: str) -> tuple[list[dict], list[dict]]:
    def row(policy, kind, N, seed, vf, ep, total):
        comp = 0.01 * (N if N > 0 else 12) * 50
        violation = total >= 20.0
        return {"policy": policy, "kind": kind, "N_fixed": N, "seed": seed, "set": "test", "episode": ep, "steps": 50,
                "replicate": (0 if vf else -1) if kind == "fixed" else -1, "vf": vf,
                "performance": total - comp - (5.0 if violation else 0.0), "computation": comp,
                "constraint": 5.0 if violation else 0.0, "total": total, "violation": violation,
                "goal_reached": (not violation) and ep == 0, "solver_failures": 0, "fallback_used": 0,
                "mean_solve_time_ms": 1.0 + 0.1 * (N if N > 0 else 12), "mean_N": float(N if N > 0 else 12)}

    fixed = [row(f"N={N}", "fixed", N, -1, vf, ep, tot) for N, (w, wo) in FIXED.items()
             for vf, vals in ((True, w), (False, wo)) for ep, tot in enumerate(vals)]
    rl = [row("RL", "rl", -1, s, vf, ep, tot) for s, (w, wo) in RL_TOTALS.items()
          for vf, vals in ((True, w), (False, wo)) for ep, tot in enumerate(vals)]
    return fixed, rl


def _curve() -> pd.DataFrame:
    rows = [{"step": st, "seed": s, "total": m + (1.0 if s == 0 else -1.0) * 0.1 * m, "performance": m,
             "computation": 0.1, "constraint": 0.0, "mean_N": 10.0, "violations": 0, "vf_fits": 1, "wall_s": 1.0}
            for st, m in CURVE_MEAN.items() for s in (0, 1)]
    return pd.DataFrame(rows)


def _steps(system: str, episodes: list[dict]) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for labels in ([{"policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": -1} for N in FIXED]
                   + [{"policy": "RL", "kind": "rl", "N_fixed": -1, "seed": s} for s in RL_TOTALS]):
        for vf in (True, False):
            for ep in range(2):
                for t in range(12):
                    N = labels["N_fixed"] if labels["N_fixed"] > 0 else int(rng.integers(1, 30))
                    r = {"t": t, "N": N, "stage_cost": 1.0, "cost_performance": 1.0, "cost_computation": 0.01 * N,
                         "cost_constraint": 0.0, "cost_total": 1.0 + 0.01 * N, "violation": False,
                         "goal_reached": False, "solve_time_s": 1e-3 * (0.5 + 0.1 * N) * rng.uniform(0.8, 1.2),
                         "iterations": 5, "success": True, "fallback_used": False, "plan_reused": False,
                         **labels, "vf": vf, "episode": ep, "set": "test",
                         "replicate": (0 if vf else -1) if labels["kind"] == "fixed" else -1}
                    if system == "cart_pendulum":
                        r.update(x0=0.01 * t, x1=0.0, x2=0.1 * np.sin(t), x3=0.0, u0=0.1,
                                 reference=0.5 if t < 6 else -0.5)
                    else:
                        heading = episodes[ep]["heading"]
                        r.update(x0=0.3 * t * np.cos(heading) + 0.1 * (N % 3), x1=0.3 * t * np.sin(heading),
                                 x2=heading, u0=3.0, u1=0.0, clearance=2.0 - 0.1 * t, goal_distance=20.0 - 0.3 * t)
                    rows.append(r)
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def _synthetic(tmp_path_factory) -> Path:
    return build_project(tmp_path_factory.mktemp("synthetic"))


@pytest.fixture()
def project(_synthetic: Path, tmp_path: Path) -> Path:
    """A fresh copy of the synthetic project (tests may change it)."""
    shutil.copytree(_synthetic, tmp_path / "project")
    return tmp_path / "project"


def build_project(tmp_path: Path) -> Path:
    """Hand-made records of both systems under ``tmp_path`` (the layout the pipeline writes)."""
    from ahmpc.envs import make_plant
    from ahmpc.rollout.episode_sets import save_test_set

    cfg = load_config(PARAMS)
    (tmp_path / "reports" / "eval").mkdir(parents=True)
    (tmp_path / "reports" / "rl").mkdir(parents=True)
    (tmp_path / "reports" / "timings").mkdir(parents=True)
    for system in ("cart_pendulum", "collision_avoidance"):
        rng = np.random.default_rng(1)
        plant = make_plant(cfg, system)
        episodes = [plant.sample_episode(rng) for _ in range(2)]
        save_test_set(episodes, records.Records(tmp_path).test_set(system), system, 1)
        fixed, rl = _episode_rows(system)
        pd.DataFrame(fixed).to_csv(tmp_path / "reports" / "eval" / f"{system}_fixed_episodes.csv", index=False)
        pd.DataFrame(rl).to_csv(tmp_path / "reports" / "eval" / f"{system}_rl_episodes.csv", index=False)
        _curve().to_csv(tmp_path / "reports" / "rl" / f"{system}_curve.csv", index=False)
        steps = _steps(system, episodes)
        steps[steps.kind == "fixed"].to_parquet(records.Records(tmp_path).steps(system, "fixed"))
        steps[steps.kind == "rl"].to_parquet(records.Records(tmp_path).steps(system, "rl"))
    pd.DataFrame(_ablation_rows()).to_csv(_ablations_path(tmp_path), index=False)
    for stage, wall in (("make_episode_sets", 1.5), ("train_horizon_policy", 100.0)):
        (tmp_path / "reports" / "timings" / f"{stage}.json").write_text(json.dumps({"stage": stage, "wall_s": wall}))
    return tmp_path


ABLATION_TOTALS = {  # (ablation, variant, N): episode totals; solve time 0.5 ms x N (x2 for ipopt)
    ("solver", "fatrop", 5): [4.0, 6.0], ("solver", "ipopt", 5): [4.0, 8.0],
    ("solver", "fatrop", 10): [3.0, 3.0], ("solver", "ipopt", 10): [3.0, 5.0],
    ("vf_features", "goal", 5): [100.0, 300.0], ("vf_features", "reference", 5): [7.0, 9.0],
}


def _ablations_path(root: Path) -> Path:
    path = root / "reports" / "ablations" / "collision_avoidance_episodes.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _ablation_rows() -> list[dict]:
    rows = []
    for (ablation, variant, N), totals in ABLATION_TOTALS.items():
        for ep, total in enumerate(totals):
            rows.append({"ablation": ablation, "variant": variant, "policy": f"N={N}", "kind": "fixed", "N_fixed": N,
                         "seed": -1, "vf": ablation == "vf_features", "episode": ep, "total": total,
                         "violation": False, "goal_reached": ep == 0,
                         "mean_solve_time_ms": 0.5 * N * (2 if variant == "ipopt" else 1)})
    return rows


def test_ablation_stats_match_hand_computation(project: Path):
    st = statistics.ablation_stats(records.load_ablations(project)).set_index(["ablation", "variant", "N_fixed"])
    assert st.loc[("solver", "ipopt", 5), "total"] == pytest.approx(6.0)
    assert st.loc[("solver", "ipopt", 5), "total_sd"] == pytest.approx(math.sqrt(8.0))
    assert st.loc[("solver", "ipopt", 10), "solve_ms"] == pytest.approx(10.0)
    assert st.loc[("vf_features", "goal", 5), "goals"] == 1 and st.loc[("vf_features", "goal", 5), "episodes"] == 2
    table = markdown.ablation_table(statistics.ablation_stats(records.load_ablations(project)), "vf_features")
    assert "| 5 | 200.0 ± 141.4 | 1/2 | 2.50 | 8.00 ± 1.41 | 1/2 | 2.50 |" in table  # 3 significant digits
    rep.write_report(load_config(PARAMS), project)
    text = (project / "reports" / "results.md").read_text()
    assert "## Design choices of the unicycle MPC" in text and "fatrop: total" in text


def test_convergence_step_on_made_up_curve():
    assert statistics.convergence_step(_curve()) == 300
    # a curve that keeps moving at the end has not converged
    moving = pd.DataFrame({"step": [0, 1, 2], "seed": 0, "total": [10.0, 5.0, 1.0]})
    assert statistics.convergence_step(moving) is None
    flat = pd.DataFrame({"step": [0, 10, 20], "seed": 0, "total": [1.0, 1.0, 1.0]})
    assert statistics.convergence_step(flat) == 0
    # a late excursion out of the band moves the convergence step past it
    late = pd.DataFrame({"step": [0, 1, 2, 3, 4], "seed": 0, "total": [10.0, 10.2, 13.0, 10.0, 10.0]})
    assert statistics.convergence_step(late) == 3


def test_curve_jumps_find_the_late_spike_and_ignore_the_early_one():
    totals = {0: [10.0, 10.0, 10.0, 30.0, 10.0], 1: [10.0, 100.0, 10.0, 10.0, 10.0]}
    curve = pd.DataFrame([{"step": st, "seed": s, "total": t} for s, ts in totals.items() for st, t in enumerate(ts)])
    j = statistics.curve_jumps(curve)  # late curve: steps >= 0.5 * 4
    assert j["from_step"] == 2 and j["evaluations"] == 3
    assert j["mean_curve"] == {"ratio": pytest.approx(2.0), "step": 3}  # mean 10, 20, 10
    assert j["worst_seed"] == {"ratio": pytest.approx(3.0), "step": 3, "seed": 0}  # seed 1's 10x is early
    flat_then_zero = pd.DataFrame({"step": [0, 1, 2, 3], "seed": 0, "total": [0.0, 0.0, 0.0, 1.0]})
    assert statistics.curve_jumps(flat_then_zero)["worst_seed"]["ratio"] == math.inf
    assert statistics.curve_jumps(flat_then_zero.iloc[:3])["mean_curve"]["ratio"] == 1.0
    one = pd.DataFrame({"step": [0], "seed": 0, "total": [1.0]})
    assert statistics.curve_jumps(one)["mean_curve"]["ratio"] is None


def test_metrics_match_hand_computation(project: Path):
    rep.write_report(load_config(PARAMS), project)
    metrics = json.loads((project / "reports" / "metrics.json").read_text())
    for system in ("cart_pendulum", "collision_avoidance"):
        m = metrics[system]
        assert m["best_fixed_horizon"] == 10 and m["best_fixed_cost"] == pytest.approx(9.0)
        assert m["second_best_fixed_horizon"] == 20 and m["second_best_fixed_cost"] == pytest.approx(10.0)
        assert m["rl_cost_mean"] == pytest.approx(8.0)
        assert m["rl_cost_std"] == pytest.approx(math.sqrt(2.0))
        assert m["rl_improvement_pct"] == pytest.approx(100.0 / 9.0)
        assert m["rl_improvement_over_second_pct"] == pytest.approx(20.0)
        assert m["rl_cost_mean_novf"] == pytest.approx(9.0)
        assert m["vf_improvement_pct"] == pytest.approx({"5": 50.0, "10": 10.0, "20": 0.0, "RL": 100.0 / 9.0})
        assert m["convergence_steps"] == 300
        # late curve from step 200: means 20, 10.4, 9.6 (both seeds scale them by 1.1 and 0.9)
        assert m["curve_late_jumps"]["mean_curve"] == {"ratio": pytest.approx(20.0 / 10.4), "step": 300}
        assert m["curve_late_jumps"]["worst_seed"]["ratio"] == pytest.approx(20.0 / 10.4)
        assert m["rl_mean_horizon"] == pytest.approx(12.0)
        assert m["rl_beats_all_fixed"] is True
        assert m["violations"] == {"N=5": 0, "N=10": 0, "N=20": 0, "RL": 0}
        assert m["violations_novf"] == {"N=5": 2, "N=10": 0, "N=20": 0, "RL": 0}
        assert m["episodes"]["RL"] == 4
        # short horizons (5, 10) vs long (20)
        assert m["vf_improvement_short_mean_pct"] == pytest.approx(30.0)
        assert m["vf_improvement_long_mean_pct"] == pytest.approx(0.0)
        assert m["vf_lowers_fixed_horizons"] == [5, 10] and m["vf_fixed_horizons"] == 3  # N=20: 0 %, not lower
        assert m["episodes_per_replicate"] == {"N=5": [2], "N=10": [2], "N=20": [2]}
    assert metrics["collision_avoidance"]["goals_reached"] == {"N=5": 1, "N=10": 1, "N=20": 1, "RL": 2}
    assert metrics["collision_avoidance"]["timeouts_novf"]["N=5"] == 0  # both episodes ended in a violation
    assert "goals_reached" not in metrics["cart_pendulum"]
    assert metrics["collision_avoidance"]["goals_per_replicate"] == {"N=5": [1], "N=10": [1], "N=20": [1]}
    assert "goals_per_replicate" not in metrics["cart_pendulum"]
    text = (project / "reports" / "results.md").read_text()
    assert text.startswith("# Results") and "generated" in text
    assert "figures/test_costs.png" in text and "| paper finding | paper | ours (test set) |" in text
    assert "101.5" in text  # total wall time of the stages
    assert "at 2 of 3 fixed horizons (N = 5, 10), a majority." in text
    assert "Goals per collection replicate (fixed horizons with VF): N=5 1/2; N=10 1/2; N=20 1/2." in text
    assert "the largest change between consecutive evaluations is 1.92x for the mean over seeds (at step 300)" in text


def test_metrics_json_is_plain(project: Path):
    # a policy without its no-VF counterpart gives NaN improvements -> null, never NaN
    path = project / "reports" / "eval" / "cart_pendulum_fixed_episodes.csv"
    df = pd.read_csv(path)
    df[~((df.policy == "N=20") & ~df.vf)].to_csv(path, index=False)
    rep.write_report(load_config(PARAMS), project)
    raw = (project / "reports" / "metrics.json").read_text()
    assert "NaN" not in raw
    assert json.loads(raw)["cart_pendulum"]["vf_improvement_pct"]["20"] is None


def test_missing_file_names_the_stage(tmp_path: Path):
    with pytest.raises(FileNotFoundError, match="evaluate_fixed_horizons"):
        records.load_episodes(tmp_path, "cart_pendulum")


def test_figures_stage_writes_pngs(project: Path):
    from ahmpc.analysis.figures import FIGURE_NAMES
    from ahmpc.stages.figures import main

    main(["--params", str(PARAMS), "--root", str(project), "--formats", "png", "--dpi", "50"])  # fast
    for name in FIGURE_NAMES:
        png = project / "reports" / "figures" / f"{name}.png"
        assert png.is_file() and png.stat().st_size > 5_000, name
    assert (project / "reports" / "timings" / "figures.json").is_file()


def test_figures_drawn_side_by_side_are_the_files_of_one_process(project: Path, tmp_path: Path):
    """The stage draws every figure in its own pool job (fresh worker processes); each file is
    the one a single process drawing them all in a row writes (the style is every job's own)."""
    from ahmpc.analysis.figures import FIGURE_NAMES, make_figures
    from ahmpc.stages.figures import main

    alone = tmp_path / "alone"
    shutil.copytree(project, alone)
    main(["--params", str(PARAMS), "--root", str(project), "--formats", "png", "--dpi", "50"])
    in_a_row = make_figures(load_config(PARAMS), alone, formats=("png",), dpi=50)
    assert sorted(p.stem for p in in_a_row) == sorted(FIGURE_NAMES)
    for path in in_a_row:
        assert (project / "reports" / "figures" / path.name).read_bytes() == path.read_bytes(), path.name


def test_a_figure_saved_twice_gives_the_same_bytes(tmp_path: Path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ahmpc.analysis.figures import save

    paths = []
    for run, epoch in (("a", "1000000000"), ("b", "1900000000")):  # saved at two dates (matplotlib reads it)
        monkeypatch.setenv("SOURCE_DATE_EPOCH", epoch)
        fig, ax = plt.subplots()
        ax.plot([0, 1, 2], [1, 0, 2])
        paths.append(save(fig, tmp_path / run, "f", dpi=50))
    for first, second in zip(*paths):
        assert first.suffix in (".png", ".pdf") and first.read_bytes() == second.read_bytes(), first.name


# ------------------------------------------------ the schema the runner really writes


def test_report_and_figures_read_what_the_runner_writes(evaluation_root: Path, tmp_path: Path):
    """The records of the real rollout code (shared fixture) go through report and figures;
    the metrics match numbers recomputed from the episode rows."""
    from ahmpc.analysis.figures import FIGURE_NAMES, make_figures

    root = tmp_path / "root"
    shutil.copytree(evaluation_root, root)
    cfg = load_config(root / "params.yaml")
    rep.write_report(cfg, root)
    metrics = json.loads((root / "reports" / "metrics.json").read_text())
    for system in ("cart_pendulum", "collision_avoidance"):
        eps = records.load_episodes(root, system)
        assert set(records.EPISODE_COLUMNS) <= set(eps.columns)
        assert set(records.LABELS) <= set(eps.columns) and eps.vf.dtype == bool
        rl = eps[(eps.policy == records.RL) & eps.vf]
        m = metrics[system]
        assert m["rl_cost_mean"] == pytest.approx(rl.groupby("seed").total.mean().mean())
        fixed = eps[(eps.kind == "fixed") & eps.vf].groupby("N_fixed").total.mean()
        assert m["best_fixed_horizon"] == int(fixed.idxmin())
        assert m["best_fixed_cost"] == pytest.approx(fixed.min())
        assert m["episodes"] == {"N=3": 2, "N=6": 2, "RL": 4}
        steps = records.load_steps(root, system)
        assert {"t", "x0", "u0", *records.STEP_SCALARS} <= set(steps.columns)
        # episode rows summarise their step rows
        per_ep = steps.groupby(["policy", "seed", "vf", "episode"]).cost_total.sum()
        joined = eps.set_index(["policy", "seed", "vf", "episode"]).total
        np.testing.assert_allclose(per_ep.sort_index().to_numpy(), joined.sort_index().to_numpy(), rtol=1e-12)
    written = make_figures(cfg, root, formats=("png",), dpi=40)
    assert sorted(p.stem for p in written) == sorted(FIGURE_NAMES)


def test_per_replicate_counts_and_vf_majority_on_made_up_records():
    """One replicate's misses stay visible (not averaged away), and the VF-lowers count is paired."""
    rows = [{"policy": "N=5", "kind": "fixed", "vf": True, "replicate": r, "goal_reached": g}
            for r, goals in ((1, [True, True]), (0, [False, True])) for g in goals]
    rows += [{"policy": "N=5", "kind": "fixed", "vf": False, "replicate": -1, "goal_reached": True},
             {"policy": "RL", "kind": "rl", "vf": True, "replicate": -1, "goal_reached": False}]
    eps = pd.DataFrame(rows)
    assert statistics.per_replicate(eps, "goal_reached") == {"N=5": [1, 2]}  # replicate 0 first
    assert statistics.per_replicate(eps) == {"N=5": [2, 2]}  # episodes per replicate
    assert statistics.vf_lowers_fixed({"N=5": 50.0, "N=10": 0.0, "N=20": -3.0, "N=30": math.nan, "RL": 9.0}) == ([5], 3)
    m = {"vf_lowers_fixed_horizons": [5, 15], "vf_fixed_horizons": 4,
         "goals_per_replicate": {"N=5": [7, 10]}, "episodes_per_replicate": {"N=5": [10, 10]}}
    assert markdown.vf_lowers(m).endswith("at 2 of 4 fixed horizons (N = 5, 15), not a majority.")
    assert markdown.per_replicate_goals(m) == "N=5 7/10, 10/10"
