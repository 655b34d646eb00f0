"""Learning the horizon: SAC (``sac.backend``, :mod:`ahmpc.agents.sac`) on the horizon env, value function jointly.

The SAC agent interacts with a :class:`~ahmpc.envs.horizon.HorizonEnv` (built by
:func:`~ahmpc.envs.horizon.make_horizon_env`) whose terminal cost is a learner that adds every transition and refits the MPC's quadratic value function every
``value_function.refit_every`` steps (pushed into the MPC as NLP parameters). A callback
scores the deterministic policy on the stored test set every ``sac.eval_every`` steps
(the training curve), with the value function as it is at that moment.

The learner's refits follow ``value_function`` (:class:`~ahmpc.value_function.ValueFunctionLearner`):
``polyak < 1`` smooths them (the replay buffer then sees a slowly moving terminal cost rather
than a jump every ``refit_every`` steps), ``structure`` and ``violation`` shape the fit.
``value_function.fit_mode`` is the fixed-horizon collection's (:mod:`ahmpc.collect`): the agent
always learns its value function jointly.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback

from ahmpc.agents.sac import SACHorizon, make_sac, save_sac
from ahmpc.config import Config
from ahmpc.envs.horizon import HorizonEnv, make_horizon_env
from ahmpc.rollout.evaluate import evaluate_policy
from ahmpc.rollout.records import curve_row
from ahmpc.value_function import ValueFunctionLearner


class TestSetCurve(BaseCallback):
    """Scores the deterministic policy on the test set every ``every`` steps before ``total``.

    The point at ``total`` is left to the caller, after ``learn`` returns: SB3 calls the
    callback at the last environment step *before* the last gradient step, so an evaluation
    there would score a policy one update older than the one saved.
    """

    def __init__(self, cfg: Config, system: str, env: HorizonEnv, episodes: list[dict], every: int, total: int,
                 learner: ValueFunctionLearner, seed: int, progress: bool):
        super().__init__()
        self.cfg, self.system, self.episodes, self.every, self.total = cfg, system, episodes, every, total
        self.learner, self.seed, self.progress = learner, seed, progress
        # the evaluation env shares the (stateless) MPC, so no solver is built twice
        self.eval_env = make_horizon_env(cfg, system, mpc=env.mpc)
        self.rows: list[dict[str, Any]] = []
        self.t0 = time.perf_counter()

    def evaluate(self) -> None:
        self.eval_env.terminal_cost = self.learner.vf  # the value function as learned so far (fixed)
        policy = SACHorizon(self.model, self.cfg.mpc.horizon_max)
        _, eps = evaluate_policy(self.eval_env, policy, self.episodes, {"seed": self.seed})
        row = curve_row(self.num_timesteps, self.model._n_updates, self.seed, eps, self.learner.n_fits,
                        time.perf_counter() - self.t0)
        self.rows.append(row)
        if self.progress:
            print(f"[train {self.system} seed={self.seed}] step {row['step']}: test total {row['total']:.3f} "
                  f"(mean N {row['mean_N']:.1f}, violations {row['violations']}, {row['wall_s']:.0f} s)", flush=True)

    def _on_training_start(self) -> None:
        self.evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0 and self.num_timesteps < self.total:
            self.evaluate()
        return True


def train_horizon_policy(cfg: Config, system: str, seed: int, episodes: list[dict], out_dir: Path,
                         total_steps: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Train one SAC run; writes ``model.safetensors``, ``value_function.json``, ``curve.csv``."""
    total_steps = cfg.sac.total_steps if total_steps is None else total_steps
    t0 = time.perf_counter()
    env = make_horizon_env(cfg, system)
    learner = env.terminal_cost = ValueFunctionLearner.for_model(env.plant.model, cfg)
    model = make_sac(cfg, env, seed, system)
    curve = TestSetCurve(cfg, system, env, episodes, cfg.sac.eval_every, total_steps, learner, seed, progress)
    model.learn(total_timesteps=total_steps, callback=curve, progress_bar=False)
    curve.evaluate()  # the policy and value function that are saved below
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_sac(model, out_dir / "model.safetensors")
    learner.vf.save(out_dir / "value_function.json")
    pd.DataFrame(curve.rows).to_csv(out_dir / "curve.csv", index=False)
    return {"system": system, "seed": seed, "steps": total_steps, "vf_fits": learner.n_fits,
            "final_test_total": curve.rows[-1]["total"], "wall_s": time.perf_counter() - t0}
