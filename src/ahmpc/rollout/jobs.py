"""Evaluation jobs: one policy (with or without its value function) on a stored episode set."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd

from ahmpc.agents import HorizonPolicy
from ahmpc.config import Config, LearnerConfig
from ahmpc.envs.horizon import HorizonEnv, make_horizon_env
from ahmpc.mpc import shared_mpc
from ahmpc.rollout.evaluate import evaluate_policy
from ahmpc.value_function import QuadraticValueFunction


def evaluate_job(cfg: Config, system: str, policy: HorizonPolicy | Callable[[HorizonEnv], HorizonPolicy],
                 vf_path: str | None, use_vf: bool, episodes: list[dict], labels: dict,
                 record_dir: str | None, progress: str | None = None, learner: LearnerConfig | None = None,
                 N_star: int | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score ``policy`` on ``episodes``; the value function from ``vf_path`` if ``use_vf``.

    ``learner`` and ``N_star``: the observation and action of a learned policy's env
    (:class:`ahmpc.envs.horizon.HorizonEnv`; ``None`` for every other policy).

    ``policy`` may be a factory taking the env, for a policy bound to it (iterative deepening
    solves the env's MPC itself). With ``progress`` (e.g. ``"cart_pendulum test N=10"``) one
    line with the mean total and mean horizon is printed when done."""
    vf = QuadraticValueFunction.load(vf_path) if (use_vf and vf_path) else None
    env = make_horizon_env(cfg, system, shared_mpc(cfg, system), terminal_cost=vf, learner=learner, N_star=N_star)
    if not hasattr(policy, "horizon"):
        policy = policy(env)
    steps, eps = evaluate_policy(env, policy, episodes, {**labels, "vf": bool(use_vf)},
                                 Path(record_dir) if record_dir else None, system)
    if progress is not None:
        print(f"[evaluate {progress}] vf={bool(use_vf)}: mean total {eps.total.mean():.3f}, "
              f"mean N {eps.mean_N.mean():.1f}", flush=True)
    return steps, eps
