"""Warm-start shifting and the failure path of the MPC (``ahmpc.mpc.controller``).

* ``_shift_w`` / ``_shift_g`` map stage ``k`` of the new horizon to stage ``k + shift`` of
  the old one, repeat the last stage when the new horizon is longer and drop the tail when
  shorter; checked entry by entry on vectors that encode their own stage and component.
* A solve that fails in every attempt applies the previous plan shifted one step.
* When the primary solver fails (forced: one iteration), the fallback solves the same NLP
  to the same optimum and the record says so.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ahmpc.config import with_solver_options
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.mpc import make_mpc
from ahmpc.mpc.controller import _shift_g, _shift_w
from ahmpc.mpc.ocp import solver_options

SYSTEMS = ["cart_pendulum", "collision_avoidance"]


def _labelled_w(ocp) -> np.ndarray:
    """``w`` whose entry of x_k[i] is 1000 + 10 k + i, u_k[i] 2000 + ..., s_k[i] 3000 + ..."""
    w = np.full(ocp.nw, np.nan)
    for base, idx in ((1000, ocp.idx_x), (2000, ocp.idx_u), (3000, ocp.idx_s)):
        for k in range(idx.shape[0]):
            for i in range(idx.shape[1]):
                if idx[k, i] >= 0:
                    w[idx[k, i]] = base + 10 * k + i
    return w


def _labelled_g(ocp) -> np.ndarray:
    g = np.full(ocp.ng, np.nan)
    g[ocp.idx_init] = 500 + np.arange(len(ocp.idx_init))
    for base, idx in ((1000, ocp.idx_gap), (2000, ocp.idx_path)):
        for k in range(idx.shape[0]):
            for i in range(idx.shape[1]):
                if idx[k, i] >= 0:
                    g[idx[k, i]] = base + 10 * k + i
    return g


@pytest.mark.parametrize("system", SYSTEMS)
@pytest.mark.parametrize("N_old, N_new, shift", [(5, 5, 1), (5, 3, 1), (3, 6, 1), (4, 4, 0), (6, 2, 2)])
def test_shift_maps_stage_k_to_k_plus_shift(cfg, system, N_old, N_new, shift):
    mpc = make_mpc(cfg, system)
    o, n = mpc.ocp(N_old), mpc.ocp(N_new)
    fill = np.full(n.nw, -1.0)
    new = _shift_w(_labelled_w(o), o, n, shift, fill)
    assert not np.isnan(new).any()
    nx, nu, ns = mpc.model.nx, mpc.model.nu, mpc.model.n_soft
    for k in range(N_new + 1):
        src = min(k + shift, N_old)  # padding repeats the last old stage
        np.testing.assert_array_equal(new[n.idx_x[k]], 1000 + 10 * src + np.arange(nx))
        if k < N_new:
            np.testing.assert_array_equal(new[n.idx_u[k]], 2000 + 10 * min(k + shift, N_old - 1) + np.arange(nu))
        if k >= 1 and ns:
            np.testing.assert_array_equal(new[n.idx_s[k]], 3000 + 10 * src + np.arange(ns))

    lam = _shift_g(_labelled_g(o), o, n, shift)
    assert lam.shape == (n.ng,) and not np.isnan(lam).any()
    np.testing.assert_array_equal(lam[n.idx_init], 500 + np.arange(nx))  # x_0 - xbar keeps its multiplier
    for k in range(N_new):
        np.testing.assert_array_equal(lam[n.idx_gap[k]], 1000 + 10 * min(k + shift, N_old - 1) + np.arange(nx))
    n_path = n.idx_path.shape[1]
    for k in range(1, N_new + 1):
        if n_path:
            np.testing.assert_array_equal(lam[n.idx_path[k]], 2000 + 10 * min(k + shift, N_old) + np.arange(n_path))


def _first_and_second_state(cfg, system, N):
    """A solved first step (warm start) and the state, input and parameters of the second."""
    mpc = make_mpc(cfg, system)
    env = make_horizon_env(cfg, system, mpc=mpc)
    env.reset(seed=5)
    env.step_horizon(N)
    p = env.plant
    return env.warm, p.x.copy(), env.u_prev.copy(), p.mpc_parameters(N)


@pytest.mark.parametrize("system", SYSTEMS)
def test_failed_solve_applies_the_shifted_previous_plan(cfg, system):
    N = 8
    warm, x0, u_prev, P_stage = _first_and_second_state(cfg, system, N)
    failing = make_mpc(with_solver_options(cfg, [system], max_iter=1, fallback="none"), system)
    rec, new_warm = failing.solve(N, x0, u_prev, P_stage, warm=warm)
    assert not rec.success and rec.plan_reused and not rec.fallback_used and rec.solver == "none"
    ocp = failing.ocp(N)
    old_x, old_u = warm.w[ocp.idx_x], warm.w[ocp.idx_u]
    np.testing.assert_array_equal(rec.x_pred[0], x0)  # the measured state replaces the predicted one
    np.testing.assert_array_equal(rec.x_pred[1:N], old_x[2:N + 1])
    np.testing.assert_array_equal(rec.x_pred[N], old_x[N])  # the last stage repeated
    np.testing.assert_array_equal(rec.u_pred[: N - 1], old_u[1:])
    np.testing.assert_array_equal(rec.u0, np.clip(old_u[1], failing.model.u_lb, failing.model.u_ub))
    np.testing.assert_array_equal(new_warm.w[ocp.idx_u], rec.u_pred)  # the next step shifts this plan again
    assert rec.cost == pytest.approx(failing.cost_of(N, new_warm.w, x0, u_prev, P_stage), rel=1e-12)


@pytest.mark.parametrize("system", SYSTEMS)
def test_fallback_solves_after_the_primary_fails(cfg, system):
    N = 8
    warm, x0, u_prev, P_stage = _first_and_second_state(cfg, system, N)
    mpc = make_mpc(with_solver_options(cfg, [system], fallback="ipopt"), system)  # the cart-pendulum's default is none
    assert mpc.cfg.solver == "fatrop"
    reference, _ = mpc.solve(N, x0, u_prev, P_stage, warm=warm)
    assert reference.success and not reference.fallback_used

    ocp = mpc.ocp(N)
    opts = solver_options(mpc.cfg.solver, mpc.cfg, ocp)
    opts["fatrop"] = {**opts["fatrop"], "max_iter": 1}  # the primary cannot converge
    ocp.solvers["primary"] = mpc._buffered(ca.nlpsol("one_iteration", "fatrop", ocp.nlp, opts), ocp)
    rec, new_warm = mpc.solve(N, x0, u_prev, P_stage, warm=warm)
    assert rec.success and rec.fallback_used and rec.solver == "ipopt" and not rec.plan_reused
    assert rec.iterations > 1  # the failed primary's iteration counts too
    assert rec.cost == pytest.approx(reference.cost, rel=1e-5, abs=10 * mpc.cfg.tol)
    # an input on its bound: each interior-point solver stops up to ~1e-4 inside it
    np.testing.assert_allclose(rec.u0, reference.u0, atol=1e-3)
    np.testing.assert_array_equal(new_warm.w[ocp.idx_u], rec.u_pred)
