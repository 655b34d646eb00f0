"""Rollouts of any horizon policy on stored episodes -> tidy records.

One row per step and one per episode (columns: :mod:`ahmpc.rollout.records`); the same
code scores fixed horizons and the RL policy, with and without the value function, on the
same stored test set. The closed loop itself is :func:`ahmpc.rollout.runner.closed_loop`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from ahmpc.agents import HorizonPolicy
from ahmpc.envs.horizon import HorizonEnv
from ahmpc.rollout.records import OPTIONAL_STEP_COLUMNS, STEP_SCALARS, episode_summary, recording_name
from ahmpc.rollout.runner import Step, closed_loop


def step_row(step: Step) -> dict[str, Any]:
    """The tidy record of one step: time, scalars, ``x<i>``/``u<i>``, the plant's diagnostics."""
    info = {"solve_time_s": step.record.solve_time_s, **step.info}  # a solving policy's own sum wins
    row = {"t": info["t"], **{k: info[k] for k in STEP_SCALARS}}
    row.update({f"x{i}": float(v) for i, v in enumerate(info["x"])})
    row.update({f"u{i}": float(v) for i, v in enumerate(info["u"])})
    row.update({k: info[k] for k in OPTIONAL_STEP_COLUMNS if k in info})
    if "horizons_tried" in info:  # a policy that solved several horizons (runner.charge_every_solve)
        row["horizons_tried"] = info["horizons_tried"]
    return row


def run_episode(env: HorizonEnv, policy: HorizonPolicy, episode: dict[str, Any],
                keep_predictions: bool = False) -> tuple[list[dict], dict, list[dict]]:
    """Roll ``policy`` out on one stored ``episode``.

    Returns the tidy step rows, the episode summary, and (if ``keep_predictions``) the
    per-step frames a rerun recording needs (:func:`ahmpc.rollout.runner.recording_frame`).
    """
    steps = list(closed_loop(env, policy, episodes=[episode], frames=keep_predictions))
    rows = [step_row(s) for s in steps]
    frames = [s.frame for s in steps] if keep_predictions else []
    return rows, episode_summary(pd.DataFrame(rows)), frames


def evaluate_policy(env: HorizonEnv, policy: HorizonPolicy, episodes: list[dict], labels: dict[str, Any],
                    record_dir: Path | None = None, system: str = "") -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score ``policy`` on every stored episode; optionally write one rerun file per episode.

    ``labels`` (e.g. ``{"policy": "N=10", "vf": True}``) are added to every row. ``system``
    only names the recordings' titles (the plant describes its own drawing).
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

            name = system or env.plant.model.name
            record_episode(Path(record_dir) / recording_name(labels, i), env.plant.recording_scene(), frames,
                           title=f"{name} {labels} episode {i}: total cost {summary['total']:.2f}")
    return pd.DataFrame(step_rows), pd.DataFrame(ep_rows)
