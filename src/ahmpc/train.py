"""Learning the horizon: SAC (``sac.backend``, :mod:`ahmpc.agents.sac`), or PPO for the categorical
``learner.action: grid`` (:mod:`ahmpc.agents.ppo`), on the horizon env, with the options of ``learner``.

The SAC agent interacts with a :class:`~ahmpc.envs.horizon.HorizonEnv` (built by
:func:`~ahmpc.envs.horizon.make_horizon_env` with ``learner``'s action, hold, penalty and
observation). Its terminal cost is, with ``learner.value_function: joint``, a learner that adds
every transition and refits the MPC's quadratic value function every
``value_function.refit_every`` steps (pushed into the MPC as NLP parameters), or with ``frozen``
the value function of the ``N*`` collection, fixed for the whole run.

:class:`Checkpoints` scores the deterministic policy, with the value function as it is at that
moment, every ``sac.eval_every`` steps, at step 0 (the untrained actor) and after the last step,
on the validation set (the choice of the checkpoint, ``learner.checkpoint``) and on the test set
(the training curve, for reporting only). The step-0 checkpoint and the chosen one are saved as
actors (:func:`ahmpc.agents.learned.save_policy`, ``actor_only``) with their value functions (and, with
``learner.normalize``, the observation normalisation they were trained with).

The learner's refits follow ``value_function`` (:class:`~ahmpc.value_function.ValueFunctionLearner`):
``polyak < 1`` smooths them, ``structure`` and ``violation`` shape the fit; with
``learner.buffer: prune`` the replay buffer drops every transition made under an older value
function (:func:`ahmpc.agents.sac.value_function_aged_buffer`). ``value_function.fit_mode`` is
the fixed-horizon collection's (:mod:`ahmpc.collect`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback

from ahmpc.agents.learned import make_agent, save_policy
from ahmpc.agents.sac import SACHorizon, value_function_aged_buffer, zero_mean_layer
from ahmpc.config import Config, to_dict
from ahmpc.envs.horizon import HorizonEnv, make_horizon_env
from ahmpc.mpc import shared_mpc
from ahmpc.rollout.evaluate import evaluate_policy
from ahmpc.rollout.records import curve_row
from ahmpc.tally import TALLY
from ahmpc.value_function import QuadraticValueFunction, ValueFunctionLearner

CHECKPOINTS = ("step0", "chosen")  # the checkpoints a run keeps (folders of its output)
CHECKPOINT_RULES = ("validation", "last")  # learner.checkpoint: training is the same under both


CHECKPOINT_ROWS = "validation_checkpoints.csv"  # a run's validation episode rows of every scored checkpoint
SCREEN_FOLDS = 2  # the screen's cross-fit: validation episodes by index mod SCREEN_FOLDS


def screened_episodes(rows: pd.DataFrame, rule: str) -> pd.DataFrame:
    """A run's validation episode rows as the screen (stage ``learner_ablations``) scores them,
    from ``rows``, the rows of every scored checkpoint (``step``, ``episode``, ``total``, ...).

    ``last``: the last checkpoint's rows (its choice reads no score). ``validation``:
    cross-fitted, so no row scores the choice it took part in: the episodes are split into
    :data:`SCREEN_FOLDS` folds by index, and each fold's rows are those of the checkpoint
    :func:`chosen_checkpoint` keeps on the other folds' rows. The run itself (the stage
    ``train_horizon_policy``) chooses on every validation episode; scoring that choice on the
    same episodes would favour every checkpointed variant by the best of its noisy scores.
    """
    if rule == "last":
        return rows[rows.step == rows.step.max()].reset_index(drop=True)
    if rows.episode.nunique() < SCREEN_FOLDS:
        raise ValueError(f"a cross-fitted checkpoint needs at least {SCREEN_FOLDS} validation episodes")
    fold = rows.episode % SCREEN_FOLDS
    parts = [rows[(fold == f) & (rows.step == chosen_checkpoint(rows[fold != f], rule))] for f in range(SCREEN_FOLDS)]
    return pd.concat(parts).sort_values("episode").reset_index(drop=True)


def chosen_checkpoint(validation: pd.DataFrame, rule: str) -> int:
    """The step of the checkpoint ``rule`` keeps, from the validation curve or its episode rows
    (``step``, ``total``):
    ``validation``: the lowest mean validation total (step 0 included; ties: the earlier step);
    ``last``: the last step."""
    if validation.empty:
        raise ValueError("no checkpoint was scored")
    if rule == "last":
        return int(validation.step.max())
    if rule not in CHECKPOINT_RULES:
        raise ValueError(f"learner.checkpoint must be one of {CHECKPOINT_RULES}, got {rule!r}")
    means = validation.groupby("step").total.mean().sort_index()
    return int(means.index[int(np.argmin(means.to_numpy()))])  # argmin: the first of equal minima


def current_value_function(env: HorizonEnv) -> QuadraticValueFunction | None:
    """The value function the env's MPC uses now (a learner's current fit, a fixed one, or none)."""
    tc = env.terminal_cost
    return tc.vf if isinstance(tc, ValueFunctionLearner) else tc


def normalizer_of(model) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The observation normalisation of ``model``'s ``VecNormalize`` env as it is now (a copy), or ``None``."""
    venv = model.get_vec_normalize_env()
    if venv is None or not venv.norm_obs:
        return None
    return np.array(venv.obs_rms.mean, dtype=float), np.array(venv.obs_rms.var, dtype=float), float(venv.clip_obs)


class Checkpoints(BaseCallback):
    """Scores the deterministic policy on the validation and test sets every ``every`` steps before ``total``.

    The point at ``total`` is left to the caller, after ``learn`` returns (:meth:`evaluate`): SB3
    calls the callback at the last environment step *before* the last gradient step, so an
    evaluation there would score a policy one update older than the one saved. Every scored
    checkpoint that :func:`chosen_checkpoint` would keep so far is saved under ``out_dir/chosen``
    (replacing the earlier one), step 0 also under ``out_dir/step0``. The validation episode rows
    of every checkpoint are kept (:attr:`validation_rows`): a rule of :data:`CHECKPOINT_RULES`
    only picks a checkpoint, it never changes the training, so one run scores every rule. Without
    a ``test`` set (the screen) no training curve is scored.
    """

    def __init__(self, cfg: Config, system: str, env: HorizonEnv, sets: dict[str, list[dict]], every: int, total: int,
                 seed: int, out_dir: Path, progress: bool):
        super().__init__()
        self.cfg, self.system, self.train_env, self.sets, self.every, self.total = cfg, system, env, sets, every, total
        self.seed, self.out_dir, self.progress = seed, Path(out_dir), progress
        # the evaluation env shares the (stateless) MPC, so no solver is built twice
        self.eval_env = make_horizon_env(cfg, system, mpc=env.mpc, learner=cfg.learner, N_star=env.N_star)
        self.rows: dict[str, list[dict[str, Any]]] = {name: [] for name in sets}
        self.validation_rows: list[pd.DataFrame] = []  # every checkpoint's validation episode rows, with its step
        self.t0 = time.perf_counter()

    def _save(self, name: str, vf: QuadraticValueFunction | None, normalizer) -> None:
        folder = self.out_dir / name
        folder.mkdir(parents=True, exist_ok=True)
        save_policy(self.model, folder / "actor.safetensors", actor_only=True)
        (vf or QuadraticValueFunction.zero(self.train_env.plant.model.nz)).save(folder / "value_function.json")
        if normalizer is not None:
            mean, var, clip = normalizer
            (folder / "normalization.json").write_text(json.dumps({"mean": mean.tolist(), "var": var.tolist(),
                                                                   "clip": clip}, indent=1) + "\n")

    def evaluate(self) -> None:
        vf = current_value_function(self.train_env)
        self.eval_env.terminal_cost = vf  # the value function as it is now (fixed during the evaluation)
        normalizer = normalizer_of(self.model)
        policy = SACHorizon(self.model, self.cfg.mpc.horizon_max, env=self.eval_env, normalizer=normalizer)
        learner = self.train_env.learner
        fits = learner.n_fits if learner is not None else 0
        for name, episodes in self.sets.items():
            _, eps = evaluate_policy(self.eval_env, policy, episodes, {"seed": self.seed, "set": name})
            row = curve_row(self.num_timesteps, self.model._n_updates, self.seed, eps, fits,
                            time.perf_counter() - self.t0)
            self.rows[name].append(row)
            if name == "validation":
                validation_eps = eps
            if self.progress:
                print(f"[train {self.system} seed={self.seed}] step {row['step']}: {name} total {row['total']:.3f} "
                      f"(mean N {row['mean_N']:.1f}, violations {row['violations']}, {row['wall_s']:.0f} s)", flush=True)
        if self.num_timesteps == 0:
            self._save("step0", vf, normalizer)
        self.validation_rows.append(validation_eps.assign(step=self.num_timesteps))
        if chosen_checkpoint(pd.DataFrame(self.rows["validation"]), self.cfg.learner.checkpoint) == self.num_timesteps:
            self._save("chosen", vf, normalizer)

    def _on_training_start(self) -> None:
        self.evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0 and self.num_timesteps < self.total:
            self.evaluate()
        return True


def training_env(cfg: Config, system: str, N_star: int | None, frozen_vf: QuadraticValueFunction | None):
    """The training env of ``cfg.learner`` (the raw :class:`HorizonEnv` and what SAC steps: the
    same env, or a ``VecNormalize`` around it)."""
    lrn = cfg.learner
    if lrn.value_function == "frozen" and frozen_vf is None:
        raise ValueError("learner.value_function frozen needs the collection's value function")
    env = make_horizon_env(cfg, system, shared_mpc(cfg, system), learner=lrn, N_star=N_star)
    env.terminal_cost = frozen_vf if lrn.value_function == "frozen" else ValueFunctionLearner.for_model(env.plant.model, cfg)
    if not lrn.normalize:
        return env, env
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    return env, VecNormalize(DummyVecEnv([lambda: Monitor(env)]), gamma=cfg.sac.gamma ** lrn.hold)


def train_horizon_policy(cfg: Config, system: str, seed: int, sets: dict[str, list[dict]], out_dir: Path,
                         total_steps: int | None = None, progress: bool = True, N_star: int | None = None,
                         frozen_vf: QuadraticValueFunction | None = None) -> dict[str, Any]:
    """Train one SAC run with the options of ``cfg.learner``; ``sets`` the ``validation`` and
    (optional) ``test`` episodes. Writes ``model.safetensors`` (the final training state),
    ``value_function.json`` (the final one), ``curve.csv`` (test set, with a test set),
    ``validation_curve.csv``, ``validation_episodes.csv`` (the chosen checkpoint's episode rows),
    :data:`CHECKPOINT_ROWS` (every checkpoint's) and the checkpoints ``step0/`` and ``chosen/``
    (``actor.safetensors``, ``value_function.json``)."""
    total_steps = cfg.sac.total_steps if total_steps is None else total_steps
    t0 = time.perf_counter()
    lrn = cfg.learner
    env, stepped = training_env(cfg, system, N_star, frozen_vf)
    sac = lrn.algorithm == "sac"
    buffer = value_function_aged_buffer() if sac and lrn.value_function == "joint" and lrn.buffer == "prune" else None
    model = make_agent(cfg, stepped, seed, system, replay_buffer_class=buffer)
    if sac:  # ahmpc.tally; PPO's updates have no benchmark, so its floor counts the MPC's solves only
        model.train = TALLY.gradient_steps(model.train, f"{system}/{cfg.sac.backend}")
    if lrn.action == "residual":
        zero_mean_layer(model)  # training starts at N*
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    checkpoints = Checkpoints(cfg, system, env, sets, cfg.sac.eval_every, total_steps, seed, out_dir, progress)
    model.learn(total_timesteps=total_steps, callback=checkpoints, progress_bar=False)
    checkpoints.evaluate()  # the policy and value function that are saved below
    save_policy(model, out_dir / "model.safetensors")
    (current_value_function(env) or QuadraticValueFunction.zero(env.plant.model.nz)).save(out_dir / "value_function.json")
    if "test" in sets:
        pd.DataFrame(checkpoints.rows["test"]).to_csv(out_dir / "curve.csv", index=False)
    validation = pd.DataFrame(checkpoints.rows["validation"])
    validation.to_csv(out_dir / "validation_curve.csv", index=False)
    chosen = chosen_checkpoint(validation, lrn.checkpoint)
    rows = pd.concat(checkpoints.validation_rows, ignore_index=True)
    rows.to_csv(out_dir / CHECKPOINT_ROWS, index=False)
    rows[rows.step == chosen].to_csv(out_dir / "validation_episodes.csv", index=False)
    at = validation.set_index("step").total
    learner = env.learner
    return {"system": system, "seed": seed, "steps": total_steps, "vf_fits": learner.n_fits if learner else 0,
            "final_test_total": checkpoints.rows["test"][-1]["total"] if "test" in sets else None,
            "checkpoint": lrn.checkpoint,
            "chosen_step": chosen, "chosen_validation_total": float(at[chosen]),
            "step0_validation_total": float(at[0]), "N_star": N_star, "learner": to_dict(lrn),
            "buffer_dropped": int(getattr(getattr(model, "replay_buffer", None), "dropped", 0)),
            "wall_s": time.perf_counter() - t0}
