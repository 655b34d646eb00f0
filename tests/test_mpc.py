"""Properties of the variable-horizon MPC (docs/design.md, section 2).

The sharpest check is on a linear-quadratic problem: with the discounted-LQR value function as
terminal cost the optimal cost is ``x0' P x0`` for every horizon. The others: the equilibrium
gives ``u = 0``, the solver's cost equals the objective recomputed from its own trajectory,
the prediction obeys the model and the input bounds, warm starts across horizon changes land
on the cold solution, and a failed solve is a value, not an exception.
"""

from __future__ import annotations


import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from ahmpc.config import SolverConfig
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.mpc import make_mpc
from ahmpc.mpc import MPC
from ahmpc.systems import cart_pendulum
from ahmpc.systems.base import SystemModel
from ahmpc.value_function import QuadraticValueFunction



@pytest.fixture(scope="module")
def cp_mpc(cfg) -> MPC:
    """Cart-pendulum MPC as configured (fatrop, no fallback)."""
    return make_mpc(cfg, "cart_pendulum")


@pytest.fixture(scope="module")
def uni_mpc(cfg) -> MPC:
    """Unicycle MPC as configured (IPOPT)."""
    return make_mpc(cfg, "collision_avoidance")


@pytest.fixture(scope="module")
def uni_env(cfg, uni_mpc):
    return make_horizon_env(cfg, "collision_avoidance", mpc=uni_mpc)


def _num(v) -> np.ndarray:
    return np.asarray(v, dtype=float).ravel()


def _recomputed_cost(mpc: MPC, rec, x0, u_prev, P_stage, theta) -> float:
    """``sum_k gamma^k (l + D du'du) + slack cost + gamma^N V(z_N)`` from the record alone.

    The record carries no slacks; at an optimum each slack is ``max(0, -s(x_k, p_k))``
    (it is non-negative and has a positive price).
    """
    model, gamma, N = mpc.model, mpc.gamma, rec.N
    D = mpc.cfg.input_change_weight
    assert rec.x_pred.shape == (N + 1, model.nx) and rec.u_pred.shape == (N, model.nu)
    np.testing.assert_allclose(rec.x_pred[0], x0, atol=1e-9)
    J, u_last = 0.0, np.asarray(u_prev, float)
    for k in range(N):
        x, u = rec.x_pred[k], rec.u_pred[k]
        J += gamma**k * (float(model.stage_cost(x, u, P_stage[k])) + D * float(np.sum((u - u_last) ** 2)))
        u_last = u
        if model.n_soft:
            slack = np.maximum(0.0, -_num(model.soft(rec.x_pred[k + 1], P_stage[k + 1])))
            J += gamma ** (k + 1) * model.slack_weight * float(np.sum(slack))
    vf = QuadraticValueFunction.from_theta(theta, model.nz)
    J += gamma**N * float(vf(_num(model.z(rec.x_pred[N], P_stage[N]))))
    return J


def _random_vf(nz: int, seed: int, scale: float = 1.0) -> QuadraticValueFunction:
    rng = np.random.default_rng(seed)
    B = rng.normal(size=(nz, nz))
    return QuadraticValueFunction(P=scale * (B @ B.T) / nz, q=scale * rng.normal(size=nz) * 0.1, c=0.3)


# ------------------------------------------------------------------ equilibrium


@pytest.mark.parametrize("N", [1, 5, 20])
def test_upright_rest_gives_zero_input(cp_mpc, N):
    rec, _ = cp_mpc.solve(N, np.zeros(4), np.zeros(1), np.zeros((N + 1, 1)))
    assert rec.success, rec.status
    assert abs(rec.u0[0]) < 1e-6
    assert np.max(np.abs(rec.x_pred)) < 1e-6
    assert abs(rec.cost) < 1e-9


@pytest.mark.parametrize("N", [1, 20])
def test_upright_rest_elsewhere_on_the_track(cp_mpc, N):
    """Resting upright exactly at the reference is an equilibrium too (cost invariant in eta - eta_r)."""
    eta = 0.6
    rec, _ = cp_mpc.solve(N, np.array([eta, 0, 0, 0]), np.zeros(1), np.full((N + 1, 1), eta))
    assert rec.success and abs(rec.u0[0]) < 1e-6


# ---------------------------------------------- cost, model and bounds of a solve


CP_CASES = [  # (x0, reference) - the second saturates the input
    (np.array([0.2, 0.1, 0.1, -0.2]), 0.5),
    (np.array([-1.0, -0.5, 0.3, 1.0]), 1.0),
]


@pytest.fixture(scope="module")
def cp_solves(cp_mpc):
    out = []
    for i, (x0, ref) in enumerate(CP_CASES):
        for N, with_vf in ((5, False), (20, True)):
            P_stage = np.full((N + 1, 1), ref)
            P_stage[N // 2:] = -ref / 2  # a reference switch inside the horizon
            theta = _random_vf(cp_mpc.model.nz, seed=i).theta if with_vf else np.zeros(cp_mpc.ocp(N).n_theta)
            u_prev = np.array([0.7])
            rec, _ = cp_mpc.solve(N, x0, u_prev, P_stage, theta)
            out.append((rec, x0, u_prev, P_stage, theta))
    return out


@pytest.fixture(scope="module")
def uni_solves(uni_env, uni_mpc):
    """Unicycle solves next to an obstacle, so hard and soft constraints are active."""
    out = []
    env = uni_env
    env.reset(seed=5)
    p = env.plant
    for N in (10, 30):
        env.reset(options={"episode": p.episode})
        # put the vehicle close to the first obstacle, heading at it
        o = p.obstacles[0]
        p.x = np.array([o[0] - 1.3 * o[2], o[1] - 0.2, 0.0])
        P_stage = p.mpc_parameters(N)
        theta = _random_vf(uni_mpc.model.nz, seed=3, scale=0.1).theta
        u_prev = np.array([3.0, 0.0])
        rec, _ = uni_mpc.solve(N, p.x, u_prev, P_stage, theta)
        out.append((rec, p.x.copy(), u_prev, P_stage, theta))
    return out


def _check_solve(mpc, rec, x0, u_prev, P_stage, theta, rtol):
    assert rec.success, rec.status
    J = _recomputed_cost(mpc, rec, x0, u_prev, P_stage, theta)
    assert rec.cost == pytest.approx(J, rel=rtol, abs=1e-9)
    F = mpc.model.discrete(1)
    for k in range(rec.N):
        np.testing.assert_allclose(_num(F(rec.x_pred[k], rec.u_pred[k])), rec.x_pred[k + 1], rtol=0, atol=1e-6)
    tol = 1e-6  # interior-point solvers may relax bounds by ~1e-8
    assert np.all(rec.u_pred >= mpc.model.u_lb - tol) and np.all(rec.u_pred <= mpc.model.u_ub + tol)
    assert np.all(rec.x_pred[1:] >= mpc.model.x_lb - tol) and np.all(rec.x_pred[1:] <= mpc.model.x_ub + tol)
    np.testing.assert_allclose(rec.u0, rec.u_pred[0], atol=tol)
    assert np.all(rec.u0 >= mpc.model.u_lb) and np.all(rec.u0 <= mpc.model.u_ub)  # applied input: exact


def test_cart_pendulum_solve_cost_model_and_bounds(cp_mpc, cp_solves):
    for rec, x0, u_prev, P_stage, theta in cp_solves:
        _check_solve(cp_mpc, rec, x0, u_prev, P_stage, theta, rtol=1e-6)
    # the input bound is really reached in the second case, so the bound check bites
    assert max(np.max(np.abs(rec.u_pred)) for rec, *_ in cp_solves) > cp_mpc.model.u_ub[0] - 1e-4


def test_unicycle_solve_cost_model_and_bounds(uni_mpc, uni_solves):
    for rec, x0, u_prev, P_stage, theta in uni_solves:
        _check_solve(uni_mpc, rec, x0, u_prev, P_stage, theta, rtol=1e-6)
        # hard obstacle constraints hold along the prediction (k >= 1)
        for k in range(1, rec.N + 1):
            assert np.all(_num(uni_mpc.model.hard(rec.x_pred[k], P_stage[k])) >= -1e-6)
    # the soft constraint is active somewhere, so the slack term of the cost was exercised
    rec, _, _, P_stage, _ = uni_solves[0]
    soft = np.array([_num(uni_mpc.model.soft(rec.x_pred[k], P_stage[k])) for k in range(1, rec.N + 1)])
    assert soft.min() < -1e-3


def test_solver_cost_agrees_with_cost_of(cp_mpc, cp_solves):
    """The library's own objective function agrees too (a second, independent path)."""
    rec, x0, u_prev, P_stage, theta = cp_solves[-1]
    ocp = cp_mpc.ocp(rec.N)
    w = np.zeros(ocp.nw)
    w[ocp.idx_x] = rec.x_pred
    w[ocp.idx_u] = rec.u_pred
    assert cp_mpc.cost_of(rec.N, w, x0, u_prev, P_stage, theta) == pytest.approx(rec.cost, rel=1e-9)


# --------------------------------------------------------- LQ: cost(N) = x0'Px0


def _lq_model(cfg) -> SystemModel:
    """The cart-pendulum linearised at upright rest with the quadratic part of its stage cost.

    RK4 of a linear ODE is a linear map, so the MPC's one-step discretisation is an exact
    linear system ``(A_d, B_d)`` and the discounted LQR value is the exact cost-to-go.
    """
    cp = cfg.cart_pendulum
    f = cart_pendulum.dynamics(cp)
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 1)
    zero4, zero1 = np.zeros(4), np.zeros(1)
    A = np.asarray(ca.Function("A", [x, u], [ca.jacobian(f(x, u), x)])(zero4, zero1))
    B = np.asarray(ca.Function("B", [x, u], [ca.jacobian(f(x, u), u)])(zero4, zero1))
    l = cart_pendulum.model(cp).stage_cost
    H = np.asarray(ca.Function("H", [x, u, p], [ca.hessian(l(x, u, p), ca.vertcat(x, u))[0]])(zero4, zero1, zero1))
    Q, R = H[:4, :4] / 2, H[4:, 4:] / 2
    assert np.allclose(H[:4, 4:], 0) and np.all(np.linalg.eigvalsh(Q) >= -1e-12) and R[0, 0] > 0
    f_lin = ca.Function("f_lin", [x, u], [ca.mtimes(A, x) + ca.mtimes(B, u)], ["x", "u"], ["xdot"])
    stage = ca.Function("l_lq", [x, u, p], [ca.bilin(Q, x, x) + ca.bilin(R, u, u)], ["x", "u", "p"], ["l"])
    empty = ca.Function("none", [x, p], [ca.SX(0, 1)], ["x", "p"], ["h"])
    big = np.full(4, np.inf)
    return SystemModel(
        name="lq", f=f_lin, dt=cp.dt, x_lb=-big, x_ub=big, u_lb=np.array([-1e4]), u_ub=np.array([1e4]),
        np_stage=1, stage_cost=stage, hard=empty, soft=empty, slack_weight=0.0,
        z=ca.Function("z_lq", [x, p], [ca.vertcat(x, p)], ["x", "p"], ["z"]),
    ), Q, R


@pytest.fixture(scope="module")
def lq(cfg):
    model, Q, R = _lq_model(cfg)
    gamma = cfg.mpc.gamma
    F = model.discrete(1)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    Ad = np.asarray(ca.Function("Ad", [x, u], [ca.jacobian(F(x, u), x)])(np.zeros(4), np.zeros(1)))
    Bd = np.asarray(ca.Function("Bd", [x, u], [ca.jacobian(F(x, u), u)])(np.zeros(4), np.zeros(1)))
    # discounted LQR: sum gamma^k (x'Qx + u'Ru) is the undiscounted problem of (sqrt(g) A, sqrt(g) B)
    sg = np.sqrt(gamma)
    P = scipy.linalg.solve_discrete_are(sg * Ad, sg * Bd, Q, R)
    K = gamma * np.linalg.solve(R + gamma * Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    # Riccati residual of the discounted equation itself
    res = Q + gamma * Ad.T @ P @ Ad - gamma**2 * Ad.T @ P @ Bd @ np.linalg.solve(R + gamma * Bd.T @ P @ Bd, Bd.T @ P @ Ad) - P
    assert np.max(np.abs(res)) < 1e-8 * np.max(np.abs(P))
    scfg = SolverConfig(solver="ipopt", fallback="none", input_change_weight=0.0, max_iter=100, tol=1e-10, jit=False)
    mpc = MPC(model, scfg, gamma, horizon_max=12)
    Pz = np.zeros((5, 5))
    Pz[:4, :4] = P
    vf = QuadraticValueFunction(P=Pz, q=np.zeros(5), c=0.0)
    return mpc, P, K, vf


LQ_X0 = np.array([0.3, -0.2, 0.15, 0.4])


def test_lq_terminal_riccati_cost_is_horizon_independent(lq):
    mpc, P, K, vf = lq
    expected = float(LQ_X0 @ P @ LQ_X0)
    for N in (1, 3, 10):
        rec, _ = mpc.solve(N, LQ_X0, np.zeros(1), np.zeros((N + 1, 1)), vf.theta)
        assert rec.success, rec.status
        assert rec.cost == pytest.approx(expected, rel=1e-6), f"N={N}"
        # and the first input is the LQR feedback
        assert rec.u0[0] == pytest.approx(float((-K @ LQ_X0)[0]), rel=1e-6)
        assert np.max(np.abs(rec.u_pred)) < 0.5 * mpc.model.u_ub[0]  # bounds inactive


def test_lq_without_terminal_cost_depends_on_horizon(lq):
    mpc, P, _, _ = lq
    expected = float(LQ_X0 @ P @ LQ_X0)
    costs = []
    for N in (1, 3, 10):
        rec, _ = mpc.solve(N, LQ_X0, np.zeros(1), np.zeros((N + 1, 1)))
        assert rec.success, rec.status
        costs.append(rec.cost)
    # truncated sums of non-negative stage costs: increasing in N, below the infinite-horizon value
    assert costs[0] < costs[1] < costs[2] < expected
    assert costs[1] - costs[0] > 1e-3 * expected and costs[2] - costs[1] > 1e-3 * expected


# ----------------------------------------------------------------- horizon range


@pytest.mark.parametrize("N", [0, -1, 51])
def test_horizon_out_of_range_is_a_clear_error(cp_mpc, N):
    P_stage = np.zeros((60, 1))
    with pytest.raises(ValueError, match=r"horizon N must be an integer in \[1, 50\]"):
        cp_mpc.solve(N, np.zeros(4), np.zeros(1), P_stage)


def test_too_few_stage_parameters_is_a_clear_error(cp_mpc):
    with pytest.raises(ValueError, match="P_stage has 3 rows"):
        cp_mpc.solve(5, np.zeros(4), np.zeros(1), np.zeros((3, 1)))


# -------------------------------------------------------------------- warm start


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_warm_start_across_horizon_changes(cfg, cp_mpc, uni_mpc, system):
    """Closed loop with N = 10, 5, 20: each warm solve (shifted, truncated, padded) reaches
    the cost of a cold solve of the same problem."""
    mpc = cp_mpc if system == "cart_pendulum" else uni_mpc
    env = make_horizon_env(cfg, system, mpc=mpc)
    env.reset(seed=11)
    p = env.plant
    warm, u_prev = None, np.zeros(mpc.model.nu)
    for N in (10, 5, 20):
        P_stage = p.mpc_parameters(N)
        rec, new_warm = mpc.solve(N, p.x, u_prev, P_stage, warm=warm)
        cold, _ = mpc.solve(N, p.x, u_prev, P_stage)
        assert rec.success and cold.success, (rec.status, cold.status)
        assert not rec.fallback_used
        # both stop at the KKT tolerance tol, so the optimal costs agree to a few tol
        assert rec.cost == pytest.approx(cold.cost, rel=1e-5, abs=10 * mpc.cfg.tol)
        if warm is not None:
            assert rec.plan_reused is False
        warm = new_warm
        assert warm.N == N
        p.step(rec.u0)
        u_prev = rec.u0


# --------------------------------------------------------------- failed solves


def test_obstacle_on_the_start_fails_as_a_value(cfg, uni_env):
    """The true obstacle covers the start: the NLP is infeasible (hard constraint from k = 1),
    the env reports it and ends the episode with a violation instead of raising."""
    env = uni_env
    ep = env.plant.sample_episode(np.random.default_rng(0))
    ep["obstacles"][0] = [0.3, 0.0, 1.0]
    env.reset(options={"episode": ep})
    successes = []
    for _ in range(2):
        _, reward, terminated, truncated, info = env.step_horizon(10)
        successes.append(info["success"])
        assert np.isfinite(reward) and np.all(np.isfinite(info["u"]))
        assert env.last_record.status != "Solve_Succeeded"
        if terminated:
            assert info["violation"] and not info["goal_reached"]
            assert info["cost_constraint"] > 0
            break
    assert not any(successes)
    assert info["fallback_used"]  # the IPOPT retry was tried before giving up


def test_infeasible_projection_keeps_the_env_running(cfg, uni_env):
    """A failed solve without a collision: the *projected* obstacle grows over the vehicle
    (huge radius bias) while the true one is clear. The plant keeps stepping with the
    shifted previous plan."""
    env = uni_env
    ep = env.plant.sample_episode(np.random.default_rng(0))
    ep["obstacles"][0] = [0.8, 0.0, 0.7]  # start 0.1 m outside the true disc
    ep["bias"][:, 0, :] = [0.0, 0.0, 300.0]  # r_hat(k=1) = 0.7 + 300 * (0.8 / 12) / 49 = 1.11
    env.reset(options={"episode": ep})
    infos = []
    for _ in range(3):
        _, reward, terminated, truncated, info = env.step_horizon(10)
        infos.append(info)
        assert np.isfinite(reward)
        assert not terminated and not truncated
    assert not any(i["success"] for i in infos)
    assert infos[1]["plan_reused"] and infos[2]["plan_reused"]
    assert env.plant.t == 3


# ------------------------------------------------------------ buffered evaluation


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_buffered_solver_equals_the_dict_call(cfg, cp_mpc, uni_mpc, system):
    """``BufferedSolver`` (CasADi's FunctionBuffer) solves the same NLP as the ordinary
    ``Function`` call bit for bit, and its per-solve stats are those of that call, also when
    a solve follows another (its memory's counters are cumulative)."""
    mpc = cp_mpc if system == "cart_pendulum" else uni_mpc
    env = make_horizon_env(cfg, system, mpc=mpc)
    env.reset(seed=5)
    N = 8
    ocp = mpc.ocp(N)
    buffered = ocp.solvers["primary"]
    for step in range(3):
        p = env.plant
        args = dict(x0=mpc.initial_guess(ocp, p.x), p=ocp.pack_parameters(p.x, np.zeros(mpc.model.nu), p.mpc_parameters(N),
                                                                          np.zeros(ocp.n_theta)),
                    lam_x0=np.zeros(ocp.nw), lam_g0=np.zeros(ocp.ng))
        ours = buffered(**args)
        theirs = buffered.function(**args, lbx=ocp.lbw, ubx=ocp.ubw, lbg=ocp.lbg, ubg=ocp.ubg)
        for key in ("x", "g", "lam_x", "lam_g"):
            np.testing.assert_array_equal(ours[key], _num(theirs[key]))
        assert ours["f"] == float(theirs["f"])
        a, b = buffered.stats(), buffered.function.stats()
        assert a["success"] == b["success"] and a["iter_count"] == b["iter_count"] > 0
        for key in ("n_call_nlp_hess_l", "n_call_nlp_jac_g", "n_call_nlp_g"):
            assert a[key] == b[key] > 0
        assert 0 < a["t_wall_nlp_hess_l"] < a["t_wall_total"]
        env.step_horizon(N)


def test_buffered_solver_rejects_wrong_sizes(cp_mpc):
    ocp = cp_mpc.ocp(4)
    with pytest.raises(ValueError, match="x0 has 3 entries"):
        ocp.solvers["primary"](x0=np.zeros(3), p=np.zeros(1), lam_x0=np.zeros(ocp.nw), lam_g0=np.zeros(ocp.ng))
