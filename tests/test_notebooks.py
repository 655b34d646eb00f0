"""The analysis notebooks run headless against a tiny synthetic pipeline output.

The synthetic data directory is hand-made in the formats the evaluation stages write (episode
rows by ``ahmpc.rollout.records.episode_summary``): 2 fixed horizons and the RL policy with
2 seeds, 2 episodes each, with and without the value function, a few steps, with crafted
violations and goals. The shared fixture ``evaluation_root`` holds what the real rollout writes.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahmpc.rollout.records import episode_summary
from ahmpc.stages.notebooks import NOTEBOOKS_DIR, run_notebooks

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
HORIZONS = (5, 20)
SEEDS = (0, 1)
EPISODES = 2
LAMBDA_N = {"cart_pendulum": 3e-3, "collision_avoidance": 1e-3}


def _steps(system: str, rng: np.random.Generator, labels: dict, n_steps: int, N_of_t) -> list[dict]:
    rows = []
    for t in range(n_steps):
        N = int(N_of_t(t))
        perf = float(rng.uniform(0.1, 2.0))
        comp = LAMBDA_N[system] * N
        row = {"t": t, "N": N, "stage_cost": perf, "cost_performance": perf, "cost_computation": comp,
               "cost_constraint": 0.0, "cost_total": perf + comp, "violation": False, "goal_reached": False,
               "solve_time_s": 1e-3 * (1 + 0.1 * N), "iterations": int(rng.integers(3, 10)), "success": True,
               "fallback_used": False, "plan_reused": False}
        if system == "cart_pendulum":
            row.update(x0=rng.normal(0, 0.3), x1=rng.normal(0, 0.5), x2=rng.normal(0, 0.2),
                       x3=rng.normal(0, 0.5), u0=rng.uniform(-5, 5), reference=0.5 if t < 3 else -0.5 if t < 40 else 0.2)
        else:
            row.update(x0=0.3 * t, x1=rng.normal(0, 0.2), x2=rng.normal(0, 0.1), u0=rng.uniform(0, 5),
                       u1=rng.uniform(-4, 4), clearance=float(rng.uniform(-0.1, 3.0)),
                       goal_distance=float(max(0.0, 5.0 - 0.3 * t)))
        row.update(labels)
        rows.append(row)
    last = rows[-1]
    if system == "cart_pendulum" and labels["policy"] == "N=5" and not labels["vf"] and labels["episode"] == 0:
        last.update(violation=True, cost_constraint=10.0, cost_total=last["cost_total"] + 10.0)
    if system == "collision_avoidance" and labels["episode"] == 1 and labels["policy"] != "N=5":
        last.update(goal_reached=True)
    return rows


def _vf(path: Path, rng: np.random.Generator, nz: int = 5) -> None:
    A = rng.normal(size=(nz, nz))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"P": (A @ A.T).tolist(), "q": rng.normal(size=nz).tolist(), "c": 1.0}))


def make_synthetic_root(root: Path, seed: int = 0, horizons=HORIZONS, seeds=SEEDS, episodes: int = EPISODES,
                        steps: tuple[int, int] = (4, 8)) -> Path:
    """Write a miniature ``reports/`` tree (and value functions under ``data/``) as the evaluation stages would."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    shutil.copy(PARAMS, root / "params.yaml")  # the notebooks read the parameters of the records
    for system in ("cart_pendulum", "collision_avoidance"):
        for kind in ("fixed", "rl"):
            step_rows, ep_rows = [], []
            if kind == "fixed":
                policies = [({"policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": -1}, (lambda t, N=N: N))
                            for N in horizons]
            else:
                policies = [({"policy": "RL", "kind": "rl", "N_fixed": -1, "seed": s},
                             (lambda t, s=s: min(50, 3 + 4 * s + 2 * t))) for s in seeds]
            for labels, N_of_t in policies:
                for vf in (True, False):
                    for ep in range(episodes):
                        run = {"replicate": (0 if vf else -1) if kind == "fixed" else -1, "set": "test"}
                        lab = {**labels, **run, "vf": vf, "episode": ep}
                        rows = _steps(system, rng, lab, int(rng.integers(*steps)), N_of_t)
                        step_rows += rows
                        ep_rows.append({**lab, **episode_summary(pd.DataFrame(rows))})
            (root / "reports" / "eval").mkdir(parents=True, exist_ok=True)
            pd.DataFrame(step_rows).to_parquet(root / "reports" / "eval" / f"{system}_{kind}_steps.parquet")
            pd.DataFrame(ep_rows).to_csv(root / "reports" / "eval" / f"{system}_{kind}_episodes.csv", index=False)
        for N in horizons:
            _vf(root / "data" / "fixed" / system / "r0" / f"N{N}" / "value_function.json", rng)
        for s in seeds:
            _vf(root / "data" / "rl" / system / f"seed{s}" / "value_function.json", rng)
    return root


HEADINGS = {"vf_ablation": "Value-function ablation", "learned_horizon": "The learned horizon"}


def test_notebooks_run_on_synthetic_data(tmp_path: Path) -> None:
    root = make_synthetic_root(tmp_path / "root")
    out = tmp_path / "html"
    # about 30 s on this machine with both cores busy at normal priority; no wall-clock assertion,
    # since that only measures the contention (each cell has the stage's timeout)
    written = run_notebooks(root, out, NOTEBOOKS_DIR)
    assert sorted(p.stem for p in written) == sorted(HEADINGS)
    for name, heading in HEADINGS.items():
        html = (out / f"{name}.html").read_text()
        assert heading in html
        assert html.count('src="data:image/png;base64') >= 3  # figures are embedded
        assert "Traceback" not in html
    # the notebooks never write into the pipeline's tree
    assert not list(root.rglob("*.ipynb"))


def test_failing_notebook_fails_the_stage(tmp_path: Path) -> None:
    nb_dir = tmp_path / "nbs"
    nb_dir.mkdir()
    (nb_dir / "broken.py").write_text('# %% tags=["parameters"]\nROOT = "."\n\n# %%\nraise ValueError("boom in cell")\n')
    with pytest.raises(RuntimeError, match="boom in cell"):
        run_notebooks(tmp_path, tmp_path / "html", nb_dir)
    assert not (tmp_path / "html" / "broken.html").exists()


def test_notebooks_read_what_the_runner_writes_and_say_what_is_missing(evaluation_root: Path, tmp_path: Path) -> None:
    """On the real rollout's records (shared fixture) every section runs; on a fresh project
    (no records) both notebooks still finish and list what is missing and which stage writes it."""
    written = run_notebooks(evaluation_root, tmp_path / "html", NOTEBOOKS_DIR)
    assert sorted(p.stem for p in written) == sorted(HEADINGS)
    for name in HEADINGS:
        html = (tmp_path / "html" / f"{name}.html").read_text()
        assert "Traceback" not in html, name
        assert f"skipped: no" not in html.replace('"skipped: no', ""), name  # source lines aside, never printed
        assert "<strong>missing</strong>" not in html, name

    fresh = tmp_path / "fresh"
    fresh.mkdir()
    shutil.copy(evaluation_root / "params.yaml", fresh / "params.yaml")
    (fresh / "dvc.yaml").write_text("stages: {}\n")
    run_notebooks(fresh, tmp_path / "fresh_html", NOTEBOOKS_DIR)
    for name in HEADINGS:
        html = (tmp_path / "fresh_html" / f"{name}.html").read_text()
        assert "Traceback" not in html, name
        assert "<strong>missing</strong>, written by the stage <code>evaluate_horizon_policy</code>" in html, name
        assert f"skipped: no {'RL step' if name == 'learned_horizon' else 'evaluation'} records under {fresh.resolve()}" \
            in html, name  # the later cells say why they do not run


def test_notebooks_find_the_project_root_from_a_subfolder(tmp_path: Path, monkeypatch) -> None:
    """``jupyter nbconvert --execute notebooks/X.ipynb`` runs in ``notebooks/``: ROOT=None climbs to dvc.yaml."""
    from ahmpc.analysis.notebook import project_root

    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "notebooks").mkdir()
    monkeypatch.chdir(tmp_path / "notebooks")
    assert project_root(None) == tmp_path.resolve()
    assert project_root(str(tmp_path / "notebooks")) == (tmp_path / "notebooks").resolve()  # an explicit ROOT wins
    monkeypatch.chdir(tmp_path.parent)
    with pytest.raises(FileNotFoundError, match="no dvc.yaml"):
        project_root(None)
