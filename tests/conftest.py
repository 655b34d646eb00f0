"""Shared fixtures: the study's configuration, loaded once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

import yaml

from ahmpc.config import SYSTEMS, Config, load_config, to_dict, with_solver_options

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


@pytest.fixture(scope="session")
def cfg() -> Config:
    """``params.yaml`` with the MPC on CasADi's VM (``jit: false``), so the tests compile nothing
    on a fresh machine; ``tests/test_compiled.py`` checks that the compiled functions reach
    the same optimum. Frozen dataclasses, so sharing it across modules is safe."""
    return with_solver_options(load_config(PARAMS), SYSTEMS, jit=False)


class ObservedHorizon:
    """A deterministic stand-in for the RL policy: ``N`` in 2..5 from the observation and the seed."""

    name = "RL"

    def __init__(self, seed: int):
        self.seed = seed

    def horizon(self, obs) -> int:
        return 2 + (int(1e3 * abs(float(obs[0]))) + self.seed) % 4


@pytest.fixture(scope="session")
def evaluation_root(cfg, tmp_path_factory) -> Path:
    """A project root holding the records the pipeline writes, made by the real rollout code.

    ``evaluate_policy`` (the runner) on 2 stored test episodes of 12 steps per system: fixed
    horizons 3 and 6 and a stand-in RL policy of seeds 0 and 1 (:class:`ObservedHorizon`), each
    with and without a (random PSD) value function; labels from :mod:`ahmpc.rollout.records`,
    files at the :class:`Records` paths in the formats the stages write. The training curve has
    one row per seed at steps 0, 100, 200 from the RL episode rows (:func:`records.curve_row`); the
    ablation table relabels the fixed-horizon rows of collision avoidance (its schema, not an
    ablation). Also ``params.yaml`` and ``dvc.yaml`` (so :meth:`Records.find` sees a project).
    Report, figures and notebooks tests read it: the schema they read is the one written.
    """
    from dataclasses import replace

    import numpy as np
    import pandas as pd

    from ahmpc.agents import FixedHorizon
    from ahmpc.envs.horizon import make_horizon_env
    from ahmpc.mpc import make_mpc
    from ahmpc.rollout import records
    from ahmpc.rollout.episode_sets import draw_test_set, save_test_set
    from ahmpc.rollout.evaluate import evaluate_policy
    from ahmpc.value_function import QuadraticValueFunction

    root = tmp_path_factory.mktemp("evaluation_root")
    small = replace(cfg, test=replace(cfg.test, episodes=2), statistics=replace(cfg.statistics, reps=200),
                    cart_pendulum=replace(cfg.cart_pendulum, max_steps=12),
                    collision_avoidance=replace(cfg.collision_avoidance, max_steps=12))
    (root / "params.yaml").write_text(yaml.safe_dump(to_dict(small), sort_keys=False))
    assert load_config(root / "params.yaml") == small  # the records' own parameters
    (root / "dvc.yaml").write_text("stages: {}\n")
    rec = records.Records(root)
    rng = np.random.default_rng(0)
    for system in SYSTEMS:
        episodes = draw_test_set(small, system)
        save_test_set(episodes, rec.test_set(system), system, small.test.seed)
        env = make_horizon_env(small, system, mpc=make_mpc(small, system))
        nz = env.plant.model.nz

        def vf(path: Path) -> QuadraticValueFunction:
            B = rng.normal(size=(nz, nz))
            v = QuadraticValueFunction(P=0.1 * B @ B.T, q=np.zeros(nz), c=0.0)
            path.parent.mkdir(parents=True, exist_ok=True)
            v.save(path)
            return v

        runs = {"fixed": [(FixedHorizon(N), records.fixed_labels(N), vf(rec.model_fixed_value_function(system, N)))
                          for N in (3, 6)],
                "rl": [(ObservedHorizon(s), records.rl_labels(s), vf(rec.model_rl_value_function(system, s)))
                       for s in (0, 1)]}
        curve = []
        for kind, policies in runs.items():
            steps, eps = [], []
            for policy, labels, v in policies:
                for use_vf in (True, False):
                    env.terminal_cost = v if use_vf else None
                    run = {"replicate": -1} if kind == "fixed" and not use_vf else {}  # no VF: one run
                    st, ep = evaluate_policy(env, policy, episodes, {**labels, **run, "vf": use_vf})
                    steps.append(st)
                    eps.append(ep)
                    if kind == "rl" and use_vf:
                        curve += [records.curve_row(k, k, labels["seed"], ep, k // 100, 0.0) for k in (0, 100, 200)]
            rec.steps(system, kind).parent.mkdir(parents=True, exist_ok=True)
            rec.episodes(system, kind).parent.mkdir(parents=True, exist_ok=True)
            pd.concat(steps, ignore_index=True).to_parquet(rec.steps(system, kind))
            pd.concat(eps, ignore_index=True).to_csv(rec.episodes(system, kind), index=False)
        rec.training_curve(system).parent.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(curve).to_csv(rec.training_curve(system), index=False)
    fixed = records.load_episodes(root, "collision_avoidance", kinds=["fixed"])
    fixed = fixed[~fixed.vf]
    ablation = pd.concat([fixed.assign(ablation="solver", variant=v) for v in ("fatrop", "ipopt")]
                         + [fixed.assign(ablation="vf_features", variant=v, vf=True) for v in ("goal", "reference")],
                         ignore_index=True)
    rec.ablation_episodes("collision_avoidance").parent.mkdir(parents=True, exist_ok=True)
    ablation.to_csv(rec.ablation_episodes("collision_avoidance"), index=False)
    return root
