"""The horizon env (docs/design.md, section 4): action -> horizon, the horizon cost, episode ends, joint VF learning."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ahmpc.config import HorizonCostConfig
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.envs.horizon import action_to_horizon, horizon_cost, horizon_to_action
from ahmpc.mpc import make_mpc
from ahmpc.value_function import QuadraticValueFunction, ValueFunctionLearner

N_MAX = 50
pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")  # gymnasium's advisory warnings


@pytest.fixture(scope="module")
def cp_mpc(cfg):
    """One cart-pendulum MPC for the module (it is stateless; solvers are built once)."""
    return make_mpc(cfg, "cart_pendulum")


# ------------------------------------------------------------ action <-> horizon


def test_action_endpoints():
    assert action_to_horizon(-1.0, N_MAX) == 1
    assert action_to_horizon(1.0, N_MAX) == N_MAX
    # the float32 arrays SB3 hands over
    assert action_to_horizon(np.array([-1.0], dtype=np.float32), N_MAX) == 1
    assert action_to_horizon(np.array([1.0], dtype=np.float32), N_MAX) == N_MAX


def test_action_to_horizon_is_monotone_and_onto():
    grid = np.linspace(-1.0, 1.0, 20001)
    Ns = np.array([action_to_horizon(a, N_MAX) for a in grid])
    assert np.all(np.diff(Ns) >= 0)
    assert np.all(np.diff(Ns) <= 1)  # no horizon is skipped
    assert set(Ns.tolist()) == set(range(1, N_MAX + 1))


@pytest.mark.parametrize("a, expected", [
    (0.0, 26),  # 1 + 0.5 * 49 = 25.5 exactly -> 26
    (-0.5, 13),  # 13.25
    (0.5, 38),  # 37.75
    (-0.99, 1),  # 1.245
    (0.99, 50),  # 49.755
])
def test_action_to_horizon_hand_values_nmax50(a, expected):
    assert action_to_horizon(a, N_MAX) == expected


@pytest.mark.parametrize("N_max, a, expected", [
    # exactly representable half-way points: round half *up*, not half-to-even
    (3, -0.5, 2),  # 1.5 -> 2
    (3, 0.5, 3),  # 2.5 -> 3 (half-to-even would give 2)
    (5, -0.75, 2),  # 1.5 -> 2
    (5, -0.25, 3),  # 2.5 -> 3 (half-to-even: 2)
    (5, 0.25, 4),  # 3.5 -> 4
    (5, 0.75, 5),  # 4.5 -> 5 (half-to-even: 4)
])
def test_action_to_horizon_rounds_half_up(N_max, a, expected):
    assert action_to_horizon(a, N_max) == expected


def test_action_to_horizon_boundaries_nmax50():
    """The scaled value is k + 0.5 at a_k = (2k - 1) / 49 - 1: just below gives k, just above k + 1."""
    for k in range(1, N_MAX):
        a_k = (2 * k - 1) / (N_MAX - 1) - 1.0
        assert action_to_horizon(a_k - 1e-9, N_MAX) == k
        assert action_to_horizon(a_k + 1e-9, N_MAX) == k + 1


@pytest.mark.parametrize("a, expected", [(-3.0, 1), (-1.0001, 1), (7.0, N_MAX), (1.5, N_MAX)])
def test_out_of_range_actions_are_clipped(a, expected):
    assert action_to_horizon(a, N_MAX) == expected
    assert action_to_horizon(np.array([a], dtype=np.float32), N_MAX) == expected


def test_horizon_to_action_round_trips():
    for N in range(1, N_MAX + 1):
        a = horizon_to_action(N, N_MAX)
        assert -1.0 <= a <= 1.0
        assert action_to_horizon(a, N_MAX) == N
        assert action_to_horizon(np.float32(a), N_MAX) == N  # survives the float32 action space
    assert horizon_to_action(1, N_MAX) == -1.0 and horizon_to_action(N_MAX, N_MAX) == 1.0


# ------------------------------------------------------------------ horizon cost


def test_horizon_cost_by_hand():
    cost = HorizonCostConfig(lambda_N=3e-3, lambda_C=10.0, reward_scale=0.6)
    # violation after the 3rd step of a 100-step episode, horizon 7
    parts = horizon_cost(R_P=1.25, violation=True, t_after=3, t_max=100, N=7, cost=cost)
    assert parts["cost_performance"] == pytest.approx(1.25)
    assert parts["cost_constraint"] == pytest.approx(10.0 * (100 - 3))
    assert parts["cost_computation"] == pytest.approx(3e-3 * 7)
    assert parts["cost_total"] == pytest.approx(1.25 + 970.0 + 0.021)
    # no violation: no constraint cost, the rest unchanged
    parts = horizon_cost(R_P=1.25, violation=False, t_after=3, t_max=100, N=7, cost=cost)
    assert parts["cost_constraint"] == 0.0
    assert parts["cost_total"] == pytest.approx(1.25 + 0.021)
    # an earlier violation costs more, a later one less
    early = horizon_cost(0.0, True, 1, 100, 7, cost)["cost_constraint"]
    late = horizon_cost(0.0, True, 90, 100, 7, cost)["cost_constraint"]
    assert early == pytest.approx(990.0) and late == pytest.approx(100.0)


def _hand_stage_cost(c, x, u, eta_r):
    """Paper eq. (4) for the cart-pendulum: E_kin - E_pot + w_p (eta - eta_r)^2 + w_u u^2."""
    eta, v, beta, omega = x
    e_kin = 0.5 * c.M * v**2 + c.m * c.l * v * omega * np.cos(beta) + 2.0 / 3.0 * c.m * c.l**2 * omega**2
    e_pot = c.m * c.g * c.l * (np.cos(beta) - 1.0)
    return e_kin - e_pot + c.position_weight * (eta - eta_r) ** 2 + c.input_weight * u**2


def test_violation_terminates_with_the_hand_computed_cost(cfg, cp_mpc):
    env = make_horizon_env(cfg, "cart_pendulum", mpc=cp_mpc)
    hc = cfg.horizon_policy.cart_pendulum
    # the pole almost at the 90 deg bound and falling: no horizon-2 MPC can save it
    env.reset(options={"episode": {"x0": [0.0, 0.0, 1.5, 2.0], "references": [0.3, -0.4, 0.2]}})
    N, steps = 2, 0
    while True:
        _, reward, terminated, truncated, info = env.step_horizon(N)
        steps += 1
        if terminated or truncated:
            break
        assert steps < 5, "the pendulum should fall within a few steps"
    assert terminated and not truncated and info["violation"]
    assert abs(info["x_next"][2]) > cfg.cart_pendulum.beta_max
    t_after = steps
    assert env.plant.t == t_after
    R_P = _hand_stage_cost(cfg.cart_pendulum, info["x_next"], float(info["u"][0]), 0.3)
    R_C = hc.lambda_C * (cfg.cart_pendulum.max_steps - t_after)
    R_N = hc.lambda_N * N
    assert info["N"] == N
    assert info["cost_performance"] == pytest.approx(R_P, rel=1e-9)
    assert info["cost_constraint"] == pytest.approx(R_C)
    assert info["cost_computation"] == pytest.approx(R_N)
    assert info["cost_total"] == pytest.approx(R_P + R_C + R_N, rel=1e-9)
    assert reward == pytest.approx(-hc.reward_scale * (R_P + R_C + R_N), rel=1e-9)


def test_time_out_truncates_and_every_reward_is_the_scaled_cost(cfg, cp_mpc):
    env = make_horizon_env(cfg, "cart_pendulum", mpc=cp_mpc)
    hc = cfg.horizon_policy.cart_pendulum
    env.reset(options={"episode": {"x0": [0.0, 0.0, 0.0, 0.0], "references": [0.0]}})  # upright rest
    T = cfg.cart_pendulum.max_steps
    for t in range(1, T + 1):
        _, reward, terminated, truncated, info = env.step_horizon(1)
        assert not terminated and not info["violation"]
        assert truncated == (t == T)
        assert info["cost_constraint"] == 0.0
        assert info["cost_computation"] == pytest.approx(hc.lambda_N * 1)
        assert info["cost_total"] == pytest.approx(
            info["cost_performance"] + info["cost_constraint"] + info["cost_computation"])
        assert info["cost_performance"] == pytest.approx(info["stage_cost_next"])
        assert reward == pytest.approx(-hc.reward_scale * info["cost_total"])
    assert env.plant.t == T


def test_step_maps_the_action_and_rejects_bad_horizons(cfg, cp_mpc):
    env = make_horizon_env(cfg, "cart_pendulum", mpc=cp_mpc)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([horizon_to_action(7, N_MAX)], dtype=np.float32))
    assert info["N"] == 7 and env.last_record.N == 7 and env.last_record.x_pred.shape == (8, 4)
    for bad in (0, N_MAX + 1):
        with pytest.raises(ValueError, match="horizon N must be an integer in"):
            env.step_horizon(bad)


def test_spaces_and_the_one_terminal_cost(cfg, cp_mpc):
    """Spaces (check_env of every id: tests/test_envs.py); the terminal cost is set one way,
    ``terminal_cost`` (factory argument or attribute), and ``theta`` follows it."""
    env = make_horizon_env(cfg, "cart_pendulum", mpc=cp_mpc)
    assert env.terminal_cost is None and env.theta is None and env.learner is None
    vf = QuadraticValueFunction(P=np.eye(5), q=np.arange(5.0), c=2.0)
    env.terminal_cost = vf
    np.testing.assert_array_equal(env.theta, vf.theta)
    learner = ValueFunctionLearner(5, cfg.value_function, cfg.mpc.gamma)
    env = make_horizon_env(cfg, "cart_pendulum", mpc=cp_mpc, terminal_cost=learner)
    assert env.learner is learner
    np.testing.assert_array_equal(env.theta, learner.vf.theta)
    with pytest.raises(TypeError, match="terminal_cost must be None"):
        env.terminal_cost = vf.theta  # raw weights are not a terminal cost
    with pytest.raises(TypeError):
        make_horizon_env(cfg, "cart_pendulum", mpc=cp_mpc, value_function=vf)  # the old spellings are gone,
    for old in ("value_function", "learner"):
        with pytest.raises(AttributeError, match="set env.terminal_cost"):  # and fail loudly, not silently
            setattr(env, old, vf)
    assert env.learner is learner
    assert env.observation_space.shape == (env.plant.observation_space.shape[0] + 1,)
    assert env.action_space.shape == (1,) and env.action_space.low[0] == -1 and env.action_space.high[0] == 1


# --------------------------------------------------------- joint value-function learning


def test_learner_gets_every_transition_and_theta_updates_without_rebuilding(cfg):
    mpc = make_mpc(cfg, "cart_pendulum")  # a fresh MPC: count its solvers
    vcfg = dataclasses.replace(cfg.value_function, refit_every=25, min_samples=25, iterations=1)
    learner = ValueFunctionLearner(mpc.model.nz, vcfg, cfg.mpc.gamma)
    env = make_horizon_env(cfg, "cart_pendulum", mpc=mpc, terminal_cost=learner)
    env.reset(seed=3)
    N = 8
    thetas, refits = [], []
    for k in range(1, 31):
        theta_before = env.theta.copy()
        _, _, terminated, truncated, info = env.step_horizon(N)
        assert len(learner) == k  # exactly one transition per step
        arrays = learner.arrays()
        np.testing.assert_array_equal(arrays["z"][-1], info["z"])
        np.testing.assert_array_equal(arrays["z_next"][-1], info["z_next"])
        assert arrays["l"][-1] == info["stage_cost"]
        assert arrays["terminated"][-1] == terminated
        assert len(mpc._ocps) == 1, "only horizon N may have a solver; a theta change must not build one"
        refits.append(info["vf_refit"])
        thetas.append(theta_before)
        if terminated or truncated:
            env.reset(seed=100 + k)
    assert refits.index(True) == 24 and sum(refits) == 1  # at 25 transitions
    assert np.all(thetas[24] == 0)  # the 25th solve still used the zero value function
    assert np.any(env.theta != 0)
    np.testing.assert_array_equal(env.theta, learner.vf.theta)
    np.testing.assert_array_equal(thetas[25], env.theta)  # from the next solve on, the new fit
    # the new theta really reaches the NLP: the same problem solves differently with it
    x0, u_prev, P = env.plant.x, env.u_prev, env.plant.mpc_parameters(N)
    with_vf, _ = mpc.solve(N, x0, u_prev, P, env.theta)
    without, _ = mpc.solve(N, x0, u_prev, P, None)
    assert with_vf.cost != pytest.approx(without.cost)
    assert len(mpc._ocps) == 1
