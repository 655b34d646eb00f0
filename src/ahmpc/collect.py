"""Fixed-horizon data collection with value-function learning (paper 3.3, docs/design.md §3).

For one horizon ``N``: ``collect.steps`` closed-loop steps of the MPC with that horizon
(:func:`ahmpc.rollout.runner.closed_loop` from seeded resets), then a final fit on all the
data. ``value_function.fit_mode`` says what the MPC's terminal cost is meanwhile:

* ``joint`` (paper): the value function refitted every ``value_function.refit_every`` steps
  and used as the MPC's terminal cost from then on;
* ``offline``: no value function in the loop (the data do not depend on any fit), one fit on
  all the steps at the end, the same as :func:`fit_stored` on the stored transitions.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from ahmpc.agents import FixedHorizon
from ahmpc.config import Config
from ahmpc.envs.horizon import horizon_cost, make_horizon_env
from ahmpc.mpc import shared_mpc
from ahmpc.rollout.runner import closed_loop
from ahmpc.seeding import episode_seeds, replicate_seed, seed_sequence
from ahmpc.value_function import QuadraticValueFunction, ValueFunctionLearner


@dataclass
class CollectionResult:
    system: str
    N: int
    transitions: pd.DataFrame
    value_function: QuadraticValueFunction
    summary: dict[str, Any]


def transitions_frame(arrays: dict[str, np.ndarray], extra: dict[str, np.ndarray]) -> pd.DataFrame:
    z, z_next = arrays["z"], arrays["z_next"]
    cols = {f"z{i}": z[:, i] for i in range(z.shape[1])}
    cols.update({f"z_next{i}": z_next[:, i] for i in range(z.shape[1])})
    cols.update(l=arrays["l"], terminated=arrays["terminated"], episode_end=arrays["episode_end"], **extra)
    return pd.DataFrame(cols)


def frame_arrays(df: pd.DataFrame, cfg: Config | None = None, system: str | None = None) -> dict[str, np.ndarray]:
    """Inverse of :func:`transitions_frame` (for refits from stored data).

    With ``cfg`` and ``system`` also ``terminal_value``, the horizon env's constraint cost of each
    transition recomputed from its ``t`` and ``violation`` columns (what the learner was given).
    """
    nz = sum(1 for c in df.columns if c.startswith("z") and not c.startswith("z_next"))
    arrays = {"z": df[[f"z{i}" for i in range(nz)]].to_numpy(),
              "z_next": df[[f"z_next{i}" for i in range(nz)]].to_numpy(),
              "l": df["l"].to_numpy(), "terminated": df["terminated"].to_numpy(bool),
              "episode_end": df["episode_end"].to_numpy(bool)}
    if cfg is not None and system is not None:
        cost, t_max = getattr(cfg.horizon_policy, system), cfg.system(system).max_steps
        arrays["terminal_value"] = np.array([horizon_cost(0.0, bool(v), int(t) + 1, t_max, 0, cost)["cost_constraint"]
                                             for t, v in zip(df["t"], df["violation"])])
    return arrays


def fit_stored(cfg: Config, system: str, df: pd.DataFrame) -> QuadraticValueFunction:
    """One fit (``value_function.iterations`` sweeps from zero) on stored transitions ``df``."""
    from ahmpc.systems import make_model

    learner = ValueFunctionLearner.for_model(make_model(cfg, system), cfg)
    learner.extend(frame_arrays(df, cfg, system))
    return learner.fit()


def replicate_config(cfg: Config, replicate: int) -> Config:
    """``cfg`` with the collection root seed of ``replicate`` (replicate 0: ``cfg`` itself):
    independent collections of the same configuration (stages ``collect_fixed_horizon`` and
    ``ablations``)."""
    return dataclasses.replace(cfg, collect=dataclasses.replace(
        cfg.collect, seed=replicate_seed(cfg.collect.seed, replicate)))


def collect_fixed_horizon(cfg: Config, system: str, N: int, steps: int | None = None,
                          progress: bool = True) -> CollectionResult:
    """Run the MPC of horizon ``N`` for ``steps`` steps, learning its value function
    (jointly or offline, ``value_function.fit_mode``)."""
    steps = cfg.collect.steps if steps is None else steps
    t0 = time.perf_counter()
    ss = seed_sequence(cfg.collect.seed, "collect", system, N)
    env = make_horizon_env(cfg, system, shared_mpc(cfg, system))
    learner = ValueFunctionLearner.for_model(env.plant.model, cfg)
    joint = cfg.value_function.fit_mode == "joint"
    seeds = episode_seeds(ss, steps + 1)  # at most one episode per step
    extra: dict[str, list] = {"episode": [], "t": [], "solve_time_s": [], "success": [], "fallback_used": [],
                              "violation": []}
    episodes, violations, goals = 0, 0, 0
    with tqdm(total=steps, desc=f"collect {system} N={N}", mininterval=5.0, disable=not progress) as bar:
        for step in closed_loop(env, FixedHorizon(N), seeds=seeds, steps=steps, terminal_cost=learner if joint else None):
            info = step.info
            if not joint:  # the env adds transitions to a learner in the loop only; here they are stored
                learner.add(info["z"], info["stage_cost"], info["z_next"], step.terminated, step.done,
                            terminal_value=info["cost_constraint"], refit=False)
            for key, value in (("episode", step.episode), ("t", info["t"]), ("solve_time_s", step.record.solve_time_s),
                               ("success", info["success"]), ("fallback_used", info["fallback_used"]),
                               ("violation", info["violation"])):
                extra[key].append(value)
            bar.update()
            if step.done:
                violations += info["violation"]
                goals += info["goal_reached"]
                episodes += 1
    learner.fit()  # final fit on all the data
    arrays = learner.arrays()
    df = transitions_frame(arrays, {k: np.asarray(v) for k, v in extra.items()})
    summary = {
        "system": system, "N": N, "steps": steps, "episodes_completed": episodes,
        "violations": violations, "goals": goals, "fits": learner.n_fits,
        "solver_failure_rate": float(1 - np.mean(extra["success"])),
        "fallback_steps": int(np.sum(extra["fallback_used"])),
        "median_solve_ms": float(1e3 * np.median(extra["solve_time_s"])),
        "wall_s": time.perf_counter() - t0,
    }
    return CollectionResult(system, N, df, learner.vf, summary)
