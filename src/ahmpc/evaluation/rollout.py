"""Rollouts of any horizon policy on stored episodes -> tidy records.

One row per step and one per episode; the same code scores fixed horizons and the RL
policy, with and without the value function, on the same stored test set.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahmpc.agents import HorizonPolicy
from ahmpc.envs.horizon import HorizonEnv

STEP_SCALARS = ("N", "stage_cost", "cost_performance", "cost_computation", "cost_constraint", "cost_total",
                "violation", "goal_reached", "solve_time_s", "iterations", "success", "fallback_used", "plan_reused")


def run_episode(env: HorizonEnv, policy: HorizonPolicy, episode: dict[str, Any],
                keep_predictions: bool = False) -> tuple[list[dict], dict, list[dict]]:
    """Roll ``policy`` out on one stored ``episode``.

    Returns the tidy step rows, the episode summary, and (if ``keep_predictions``) the
    per-step dicts a rerun recording needs (predicted trajectory, projected obstacles).
    """
    obs, _ = env.reset(options={"episode": episode})
    plant = env.plant
    rows, frames = [], []
    while True:
        N = int(policy.horizon(obs))
        obs, _, terminated, truncated, info = env.step_horizon(N)
        rec = env.last_record
        info = {**info, "solve_time_s": rec.solve_time_s}
        row = {"t": info["t"], **{k: info[k] for k in STEP_SCALARS}}
        for i, v in enumerate(info["x"]):
            row[f"x{i}"] = float(v)
        for i, v in enumerate(info["u"]):
            row[f"u{i}"] = float(v)
        for key in ("reference", "clearance", "goal_distance"):
            if key in info:
                row[key] = info[key]
        rows.append(row)
        if keep_predictions:
            frame = {
                "t": info["t"], "x": info["x"], "u": info["u"], "N": N, "x_pred": rec.x_pred,
                "stage_cost": info["stage_cost"], "cost_performance": info["cost_performance"],
                "cost_computation": info["cost_computation"], "cost_constraint": info["cost_constraint"],
                "solve_time_s": info["solve_time_s"], "success": info["success"],
            }
            if "reference" in info:
                frame["reference"] = info["reference"]
                frame["reference_pred"] = info["P_stage"][:, 0]
            if hasattr(plant, "obstacles"):
                n = plant.cfg.n_obstacles
                frame["projected_obstacles"] = info["P_stage"][:, 4:].reshape(N + 1, n, 3)
                frame["reference_point"] = info["P_stage"][0, :2]
            frames.append(frame)
        if terminated or truncated:
            break
    steps = pd.DataFrame(rows)
    summary = {
        "steps": len(rows),
        "performance": float(steps.cost_performance.sum()),
        "computation": float(steps.cost_computation.sum()),
        "constraint": float(steps.cost_constraint.sum()),
        "total": float(steps.cost_total.sum()),
        "violation": bool(steps.violation.any()),
        "goal_reached": bool(steps.goal_reached.any()),
        "solver_failures": int((~steps.success.astype(bool)).sum()),
        "fallback_used": int(steps.fallback_used.sum()),
        "mean_solve_time_ms": float(1e3 * steps.solve_time_s.mean()),
        "mean_N": float(steps.N.mean()),
    }
    return rows, summary, frames


def evaluate_policy(env: HorizonEnv, policy: HorizonPolicy, episodes: list[dict], labels: dict[str, Any],
                    record_dir: Path | None = None, system: str = "") -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score ``policy`` on every stored episode; optionally write one rerun file per episode.

    ``labels`` (e.g. ``{"policy": "N=10", "vf": True}``) are added to every row.
    """
    step_rows, ep_rows = [], []
    for i, episode in enumerate(episodes):
        rows, summary, frames = run_episode(env, policy, episode, keep_predictions=record_dir is not None)
        for r in rows:
            r.update(labels, episode=i)
        step_rows.extend(rows)
        ep_rows.append({**labels, "episode": i, **summary})
        if record_dir is not None:
            from ahmpc.logging.rerun import record_episode  # the only rerun import

            tag = f"{labels.get('policy', 'policy')}_{'vf' if labels.get('vf') else 'novf'}".replace("=", "")
            if labels.get("seed", -1) >= 0:
                tag += f"_seed{labels['seed']}"
            static = dict(env.plant.episode)
            if hasattr(env.plant, "path"):
                static.update(reference=env.plant.path, goal=env.plant.goal, obstacles=env.plant.obstacles)
            record_episode(Path(record_dir) / f"{tag}_ep{i:02d}.rrd", system, frames, static,
                           title=f"{system} {labels} episode {i}: total cost {summary['total']:.2f}")
    return pd.DataFrame(step_rows), pd.DataFrame(ep_rows)
