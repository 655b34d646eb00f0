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

from ahmpc.analysis.markdown import design_choice_comparisons, render_results
from ahmpc.analysis.metrics import clean, compute, learner_ablation_results
from ahmpc.config import SYSTEMS, Config
from ahmpc.rollout.records import Records, load_ablations

SystemReport = tuple[dict[str, Any], pd.DataFrame, Any]  # metrics, test-set statistics, Protocol or None
Job = tuple[str, str | None]  # (part, system): a part of the report, one system's or (None) the study's
DESIGN = "design_choices"  # the part without a system: the unicycle MPC's design choices (stage ablations)


def report_jobs(systems=SYSTEMS) -> list[Job]:
    """The parts of the report, longest first: every system's metrics and protocol, the design
    choices, every system's learner screen. They share no draw (every interval seeds its own
    bootstrap, ``statistics.seed``), so they may be computed in any order or in parallel (the stage
    ``report`` does, :func:`report_part` each)."""
    return [("protocol", s) for s in systems] + [(DESIGN, None)] + [("learner", s) for s in systems]


def report_part(root: Path, cfg: Config, part: str, system: str | None) -> Any:
    """One job of :func:`report_jobs`: ``protocol``: the system's metrics, its test-set statistics
    and its :class:`~ahmpc.analysis.metrics.Protocol` (``None`` if its inputs are missing);
    ``learner``: the system's learner options (:func:`~ahmpc.analysis.metrics.learner_ablation_results`,
    ``None`` without the screen's records); :data:`DESIGN`: the paired comparisons of the stage
    ``ablations`` (:func:`~ahmpc.analysis.markdown.design_choice_comparisons`)."""
    if part == "protocol":
        metrics, stats, protocols = compute(root, systems=(system,), statistics=cfg.statistics)
        return metrics[system], stats[system], protocols.get(system)
    if part == "learner":
        return learner_ablation_results(root, system, cfg)
    if part == DESIGN:
        return design_choice_comparisons(cfg, load_ablations(root))
    raise ValueError(f"unknown part of the report {part!r}")


def write_outputs(cfg: Config, root: Path, parts: dict[Job, Any]) -> tuple[Path, Path]:
    """Write ``reports/metrics.json`` and ``reports/results.md`` from the result of every job of
    :func:`report_jobs` (job -> :func:`report_part`); returns both paths."""
    rec = Records(root)
    metrics, stats, protocols = {}, {}, {}
    for system in SYSTEMS:
        if ("protocol", system) not in parts:
            continue
        metrics[system], stats[system], protocol = parts["protocol", system]
        if protocol is not None:
            protocols[system] = protocol
        if parts.get(("learner", system)) is not None:
            metrics[system]["learner_ablations"] = parts["learner", system]
    rec.reports.mkdir(parents=True, exist_ok=True)
    rec.metrics.write_text(json.dumps(clean(metrics), indent=1, allow_nan=False) + "\n")
    rec.results_page.write_text(render_results(cfg, rec.root, metrics, stats, protocols, parts[DESIGN, None]))
    return rec.results_page, rec.metrics


def write_report(cfg: Config, root: Path) -> tuple[Path, Path]:
    """Write ``reports/metrics.json`` and ``reports/results.md``, one part after the other."""
    root = Records(root).root
    return write_outputs(cfg, root, {job: report_part(root, cfg, *job) for job in report_jobs()})
