"""SAC horizon policy (docs/design.md, section 4): a short training run end to end, reproducibility (both
backends, to the byte of the saved model), and SAC learning the horizon on a synthetic problem
whose cost depends on N only. Backend details: ``tests/test_sac_backends.py``."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

from ahmpc.agents.sac import BACKENDS, SAC_KIND, SAC_VERSION, SACHorizon, load_sac, make_sac
from ahmpc.artifacts import read_tensors
from ahmpc.envs.horizon import action_to_horizon, horizon_to_action, make_horizon_env
from ahmpc.rollout.episode_sets import draw_test_set
from ahmpc.rollout.evaluate import evaluate_policy
from ahmpc.train import train_horizon_policy
from ahmpc.value_function import QuadraticValueFunction, ValueFunctionLearner

pytestmark = [pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning"),
              pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning"),
              pytest.mark.filterwarnings("ignore:value function fit:RuntimeWarning")]
TOTAL_STEPS = 150
H_MAX = 10  # a small horizon range keeps the number of NLPs to build (one per horizon) small


@pytest.fixture(scope="module")
def tiny(cfg):
    """Study settings with tiny budgets: learning starts at 50, the value function refits every
    50 steps (so the joint learning really happens), one test episode, the curve evaluated at the
    start and at ``TOTAL_STEPS`` (a multiple of ``eval_every``: the case where SB3 calls the
    callback before its last gradient step). The backend is ``sb3`` whatever the study's
    (``params.yaml``): these tests read torch state; ``test_sbx_training_is_reproducible`` runs sbx."""
    return dataclasses.replace(
        cfg,
        mpc=dataclasses.replace(cfg.mpc, horizon_max=H_MAX),
        sac=dataclasses.replace(cfg.sac, learning_starts=50, eval_every=TOTAL_STEPS, backend="sb3"),
        value_function=dataclasses.replace(cfg.value_function, refit_every=50, min_samples=50),
        test=dataclasses.replace(cfg.test, episodes=1),
    )


def _clear_fit_cache():
    """Start value-function fits as in a fresh process (drops the cached cvxpy problems)."""
    import ahmpc.value_function as vf

    vf._PROBLEMS.clear()


@pytest.fixture(scope="module")
def two_runs(tiny, tmp_path_factory):
    torch.set_num_threads(1)
    episodes = draw_test_set(tiny, "cart_pendulum")
    assert len(episodes) == 1
    out = []
    for name in ("a", "b"):  # in one process: the second run must not depend on the first
        d = tmp_path_factory.mktemp(f"sac_{name}")
        summary = train_horizon_policy(tiny, "cart_pendulum", 0, {"validation": episodes, "test": episodes}, d,
                                       total_steps=TOTAL_STEPS, progress=False)
        out.append((d, summary))
    return out, episodes


def test_training_runs_end_to_end(tiny, two_runs):
    (d, summary), episodes = two_runs[0][0], two_runs[1]
    for name in ("model.safetensors", "value_function.json", "curve.csv", "validation_curve.csv",
                 "validation_episodes.csv", "step0/actor.safetensors", "chosen/actor.safetensors"):
        assert (d / name).is_file(), name
    assert summary["steps"] == TOTAL_STEPS and summary["vf_fits"] == 3  # at 50, 100, 150 transitions
    curve = pd.read_csv(d / "curve.csv")
    assert curve.step.tolist() == [0, TOTAL_STEPS]  # before training and at the end
    assert curve.vf_fits.tolist() == [0, 3]
    assert np.isfinite(curve.total).all() and (curve.total > 0).all()
    assert ((curve.mean_N >= 1) & (curve.mean_N <= H_MAX)).all()
    assert summary["final_test_total"] == pytest.approx(curve.total.iloc[-1])
    vf = QuadraticValueFunction.load(d / "value_function.json")
    assert np.any(vf.theta != 0)  # jointly learned, not the initial zero function
    model = load_sac(d / "model.safetensors", "sb3", tiny, "cart_pendulum")
    counters = read_tensors(d / "model.safetensors", SAC_KIND, SAC_VERSION)[1]["counters"]
    assert counters["num_timesteps"] == TOTAL_STEPS
    # one gradient step per step after learning_starts
    assert curve.gradient_steps.iloc[-1] == counters["n_updates"] == TOTAL_STEPS - tiny.sac.learning_starts
    env = make_horizon_env(tiny, "cart_pendulum")
    obs, _ = env.reset(seed=0)
    N = SACHorizon(model, H_MAX).horizon(obs)
    assert 1 <= N <= H_MAX
    # the curve's last point scores exactly what was saved (the evaluation stage's numbers)
    env.terminal_cost = vf
    _, eps = evaluate_policy(env, SACHorizon(model, H_MAX), episodes, {"seed": 0})
    assert eps.total.mean() == curve.total.iloc[-1]


def test_training_is_reproducible(two_runs):
    (da, sa), (db, sb) = two_runs[0]
    ca, cb = pd.read_csv(da / "curve.csv"), pd.read_csv(db / "curve.csv")
    pd.testing.assert_frame_equal(ca.drop(columns=["wall_s"]), cb.drop(columns=["wall_s"]))
    assert sa["final_test_total"] == sb["final_test_total"]
    assert json.loads((da / "value_function.json").read_text()) == json.loads((db / "value_function.json").read_text())
    # the saved model is byte-identical (no wall-clock metadata), so its DVC hash is stable
    assert (da / "model.safetensors").read_bytes() == (db / "model.safetensors").read_bytes()
    ma, mb = load_sac(da / "model.safetensors", "sb3"), load_sac(db / "model.safetensors", "sb3")
    pa, pb = ma.actor.state_dict(), mb.actor.state_dict()
    assert pa.keys() == pb.keys()
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k


def test_sbx_training_is_reproducible(tiny, two_runs, tmp_path):
    """The same tiny run with ``sac.backend: sbx``: the same seed gives the same curve, value
    function and model bytes; the stage's loader reads the model back for its system."""
    episodes = two_runs[1]
    c = dataclasses.replace(tiny, sac=dataclasses.replace(tiny.sac, backend="sbx"))
    dirs = [tmp_path / "a", tmp_path / "b"]
    for d in dirs:
        _clear_fit_cache()
        train_horizon_policy(c, "cart_pendulum", 0, {"validation": episodes, "test": episodes}, d,
                             total_steps=TOTAL_STEPS, progress=False)
    ca, cb = (pd.read_csv(d / "curve.csv") for d in dirs)
    pd.testing.assert_frame_equal(ca.drop(columns=["wall_s"]), cb.drop(columns=["wall_s"]))
    assert ca.gradient_steps.iloc[-1] == TOTAL_STEPS - c.sac.learning_starts
    assert (dirs[0] / "value_function.json").read_text() == (dirs[1] / "value_function.json").read_text()
    assert (dirs[0] / "model.safetensors").read_bytes() == (dirs[1] / "model.safetensors").read_bytes()
    for checkpoint in ("step0", "chosen"):  # the kept checkpoints too
        for name in ("actor.safetensors", "value_function.json"):
            assert (dirs[0] / checkpoint / name).read_bytes() == (dirs[1] / checkpoint / name).read_bytes()
    load_sac(dirs[0] / "model.safetensors", "sbx", c, "cart_pendulum")  # checks it was saved by sbx
    counters = read_tensors(dirs[0] / "model.safetensors", SAC_KIND, SAC_VERSION)[1]["counters"]
    assert counters == {"num_timesteps": TOTAL_STEPS, "n_updates": int(ca.gradient_steps.iloc[-1])}


def test_value_function_fit_does_not_depend_on_earlier_fits(cfg):
    env = make_horizon_env(cfg, "cart_pendulum")
    rng = np.random.default_rng(0)
    vcfg = dataclasses.replace(cfg.value_function, refit_every=10**6, min_samples=1)
    data = []
    env.reset(seed=3)
    for k in range(120):
        _, _, te, tr, info = env.step_horizon(int(rng.integers(1, 8)))
        data.append((info["z"], info["stage_cost"], info["z_next"], te, te or tr))
        if te or tr:
            env.reset(seed=100 + k)

    def fit(n):
        learner = ValueFunctionLearner(env.plant.model.nz, vcfg, cfg.mpc.gamma)
        for row in data[:n]:
            learner.add(*row)
        return learner.fit().theta

    _clear_fit_cache()  # as in a fresh process
    first = fit(50)
    second = fit(50)  # the same fit right after
    fit(120)  # another fit in between
    third = fit(50)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(first, third)


# ------------------------------------------------------------------ synthetic problem

TARGET = 17


class HorizonBandit(gym.Env):
    """One-step episodes, constant observation ``obs_value * ones(3)``; the cost depends on the
    horizon only: ``R = ((N - TARGET) / 10)^2`` with ``N = action_to_horizon(a, 50)``."""

    def __init__(self, target: int = TARGET, reward_scale: float = 0.6, obs_value: float = 0.0):
        self.target, self.reward_scale = target, reward_scale
        self.obs = np.full(3, obs_value, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.obs.copy(), {}

    def step(self, action):
        N = action_to_horizon(action, 50)
        cost = ((N - self.target) / 10.0) ** 2
        return self.obs.copy(), -self.reward_scale * cost, True, False, {"N": N}


def _greedy_N(model, env: HorizonBandit) -> int:
    return SACHorizon(model, 50).horizon(env.obs)


def _train_bandit(cfg, target: int, steps: int, seed: int, backend: str = "sb3",
                  obs_value: float = 0.0) -> tuple[int, int]:
    torch.set_num_threads(1)
    c = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, learning_starts=100, backend=backend))
    env = HorizonBandit(target, obs_value=obs_value)
    model = make_sac(c, env, seed, "cart_pendulum")
    before = _greedy_N(model, env)
    model.learn(total_timesteps=steps)
    return before, _greedy_N(model, env)


def test_bandit_env_is_a_valid_env():
    from gymnasium.utils.env_checker import check_env

    check_env(HorizonBandit(), skip_render_check=True)
    _, r, term, _, info = HorizonBandit().step(np.array([horizon_to_action(TARGET, 50)], dtype=np.float32))
    assert info["N"] == TARGET and r == 0.0 and term


@pytest.mark.parametrize("backend, obs_value", [("sb3", 0.0), ("sb3", 1.0), ("sbx", 1.0)])
def test_sac_learns_the_best_horizon(cfg, backend, obs_value):
    """With the study's SAC settings, 600 steps suffice (SB3 converges near 500), with either backend.

    Not sbx at observation 0: flax initialises biases to zero, so at a zero input every ReLU
    sits at 0 with gradient 0 and only the output biases learn (the run is then the same for
    every seed and reaches N = 17 +- 2 only after about 1200 steps, measured for seeds 0-2).
    """
    before, after = _train_bandit(cfg, TARGET, 600, seed=0, backend=backend, obs_value=obs_value)
    assert abs(before - TARGET) > 2, "the untrained policy should not already pick the target"
    assert abs(after - TARGET) <= 2, f"learned N={after}, expected {TARGET} +- 2"


@pytest.mark.slow
@pytest.mark.parametrize("target, seed", [(17, 1), (17, 2), (6, 0), (40, 0)])
def test_sac_learns_the_best_horizon_longer(cfg, target, seed):
    before, after = _train_bandit(cfg, target, 2000, seed)
    assert abs(after - target) <= 2, f"learned N={after}, expected {target} +- 2 (untrained: {before})"
