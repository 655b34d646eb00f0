"""Stage ``report``'s library side: ``reports/metrics.json`` and ``reports/results.md``.

Computed from the saved records only (written by earlier pipeline stages):

* ``reports/eval/<system>_fixed_episodes.csv`` (stage ``evaluate_fixed_horizons``),
  ``reports/eval/<system>_rl_episodes.csv`` (stage ``evaluate_horizon_policy``) and
  ``reports/eval/<system>_baselines_episodes.csv`` (stage ``evaluate_baselines``): one row per
  (set, policy, vf, replicate or seed, episode); the paper's table reads the test set, the
  protocol (:func:`ahmpc.analysis.metrics.protocol`) the validation and evaluation sets;
* ``reports/rl/<system>_curve.csv`` (stage ``train_horizon_policy``): test-set cost during
  training; ``reports/rl/<system>_training.json``: the checkpoint each seed kept;
* ``reports/eval/<system>_rl_steps.parquet``: the horizons RL chose on the evaluation set;
* ``reports/ablations/collision_avoidance_episodes.csv`` (stage ``ablations``) and
  ``reports/ablations/<system>_learner_{episodes.csv,recipe.json}`` (stage ``learner_ablations``,
  if present: the screen's episodes, and its paired comparisons and recipe as the stage chose them);
* ``reports/timings/*.json`` (every stage's wall time and floor) and the MPC benchmarks the floors
  used (``reports/bench/<machine kind>/mpc*.json``).

Where the parts live: paths, columns and loaders in :mod:`ahmpc.rollout.records`, the
statistics in :mod:`ahmpc.analysis.statistics`, the numbers of ``metrics.json`` in
:mod:`ahmpc.analysis.metrics`, the page in :mod:`ahmpc.analysis.markdown`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd

from ahmpc.analysis.markdown import render_results
from ahmpc.analysis.metrics import clean, compute, learner_ablation_results
from ahmpc.config import SYSTEMS, Config
from ahmpc.rollout.records import Records

SystemReport = tuple[dict[str, Any], pd.DataFrame, Any]  # metrics, test-set statistics, Protocol or None


def system_report(root: Path, system: str, cfg: Config) -> SystemReport:
    """One system's metrics (the learner's options included), its test-set statistics and its
    :class:`~ahmpc.analysis.metrics.Protocol` (``None`` if its inputs are missing). The systems
    share no draw (every interval seeds its own bootstrap, ``statistics.seed``), so they may be
    computed in any order or in parallel (the stage ``report`` does)."""
    metrics, stats, protocols = compute(root, systems=(system,), statistics=cfg.statistics)
    learner = learner_ablation_results(root, system, cfg)
    if learner is not None:
        metrics[system]["learner_ablations"] = learner
    return metrics[system], stats[system], protocols.get(system)


def write_outputs(cfg: Config, root: Path, parts: dict[str, SystemReport]) -> tuple[Path, Path]:
    """Write ``reports/metrics.json`` and ``reports/results.md`` from every system's
    :func:`system_report`; returns both paths."""
    rec = Records(root)
    metrics = {system: part[0] for system, part in parts.items()}
    stats = {system: part[1] for system, part in parts.items()}
    protocols = {system: part[2] for system, part in parts.items() if part[2] is not None}
    rec.reports.mkdir(parents=True, exist_ok=True)
    rec.metrics.write_text(json.dumps(clean(metrics), indent=1, allow_nan=False) + "\n")
    rec.results_page.write_text(render_results(cfg, rec.root, metrics, stats, protocols))
    return rec.results_page, rec.metrics


def write_report(cfg: Config, root: Path) -> tuple[Path, Path]:
    """Write ``reports/metrics.json`` and ``reports/results.md``, one system after the other."""
    root = Records(root).root
    return write_outputs(cfg, root, {system: system_report(root, system, cfg) for system in SYSTEMS})
