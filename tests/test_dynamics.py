"""Physics of the two systems: conservation, equilibria, integrator order, one source of f."""

from __future__ import annotations


import casadi as ca
import numpy as np
import pytest

from ahmpc.envs import make_plant

from ahmpc.mpc import make_mpc
from ahmpc.systems import cart_pendulum, collision_avoidance, make_model, rk4



@pytest.fixture(scope="module")
def f_cp(cfg):
    return cart_pendulum.dynamics(cfg.cart_pendulum)


def _total_energy(cfg, x) -> float:
    e_kin, e_pot = cart_pendulum.energies(cfg.cart_pendulum)(x)
    return float(e_kin) + float(e_pot)


def _num(v) -> np.ndarray:
    return np.asarray(v, dtype=float).ravel()


def _flow(f: ca.Function, x0, u, T: float, chunks: int, substeps: int) -> np.ndarray:
    """``chunks`` applications of an RK4 step of ``substeps`` substeps (``chunks * substeps``
    RK4 steps in all; chunking keeps the unrolled CasADi graph small)."""
    step = rk4(f, T / chunks, substeps, "chunk")
    x = np.asarray(x0, dtype=float)
    for _ in range(chunks):
        x = _num(step(x, u))
    return x


# ------------------------------------------------------------------ cart-pendulum


def test_unforced_cart_pendulum_conserves_energy(cfg, f_cp):
    """E_kin + E_pot is constant without input (a large swing: the pole passes far from upright)."""
    x0 = np.array([0.1, 0.5, 1.0, -1.0])
    T, n_chunks, substeps = 2.0, 20, 200  # h = 0.5 ms
    step = rk4(f_cp, T / n_chunks, substeps, "fine")
    E0 = _total_energy(cfg, x0)
    x, drift = x0, 0.0
    betas = []
    for _ in range(n_chunks):
        x = _num(step(x, 0.0))
        betas.append(x[2])
        drift = max(drift, abs(_total_energy(cfg, x) - E0) / abs(E0))
    assert np.ptp(betas) > 1.0, "the test state should swing the pole, not sit still"
    assert drift < 1e-6


def test_energy_rate_is_power_of_the_force(cfg, f_cp):
    """dE/dt = u * v: the only work on the system is the force on the cart (a stronger check
    than conservation, pointwise and for any input)."""
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    e_kin, e_pot = cart_pendulum.energies(cfg.cart_pendulum)(x)
    dE = ca.Function("dE", [x, u], [ca.jtimes(e_kin + e_pot, x, f_cp(x, u))])
    rng = np.random.default_rng(0)
    for _ in range(20):
        xs = rng.uniform([-1, -2, -1.4, -3], [1, 2, 1.4, 3])
        us = rng.uniform(-5, 5)
        assert float(dE(xs, us)) == pytest.approx(us * xs[1], rel=1e-9, abs=1e-12)


def test_upright_rest_is_an_equilibrium(f_cp):
    for eta in (0.0, 0.7, -1.2):  # the cart position does not matter
        assert np.array_equal(_num(f_cp([eta, 0, 0, 0], 0.0)), np.zeros(4))


def test_hanging_rest_is_an_equilibrium(f_cp):
    np.testing.assert_allclose(_num(f_cp([0, 0, np.pi, 0], 0.0)), 0.0, atol=1e-14)


def test_upright_is_unstable_and_gravity_pulls_the_pole_down(f_cp):
    """A tilted pole at rest accelerates away from upright; pushing the cart right tilts it left."""
    xdot = _num(f_cp([0, 0, 0.1, 0], 0.0))
    assert xdot[3] > 0  # omega_dot has the sign of beta
    xdot = _num(f_cp([0, 0, 0, 0], 1.0))
    assert xdot[1] > 0 and xdot[3] < 0


def test_rk4_is_fourth_order(f_cp):
    """Global error falls ~16x per halving of the step (against a very fine reference)."""
    x0, u, T = np.array([0.1, 0.5, 0.3, -0.5]), 0.5, 0.4
    ref = _flow(f_cp, x0, u, T, 40, 100)  # h = 0.1 ms
    errors = [np.linalg.norm(_num(rk4(f_cp, T, n, f"rk{n}")(x0, u)) - ref) for n in (10, 20, 40)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    for r in ratios:
        assert 12 < r < 20, f"error ratios {ratios} (errors {errors})"


# ---------------------------------------------------------------------- unicycle


def test_unicycle_without_turning_drives_a_straight_line(cfg):
    f = collision_avoidance.dynamics()
    x0 = np.array([1.0, -2.0, 0.3])
    us, T = 2.5, 1.7
    x = _num(rk4(f, T, 5, "uni")(x0, [us, 0.0]))
    expected = x0 + np.array([us * T * np.cos(0.3), us * T * np.sin(0.3), 0.0])
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12)


def test_unicycle_turns_in_place_at_zero_speed():
    f = collision_avoidance.dynamics()
    x = _num(rk4(f, 0.5, 3, "uni")([0.4, 0.2, 0.0], [0.0, 2.0]))
    np.testing.assert_allclose(x, [0.4, 0.2, 1.0], atol=1e-12)


def test_unicycle_circle_radius_is_speed_over_turn_rate():
    """Constant (u_s, u_w) drives a circle of radius u_s / u_w: after half a turn the vehicle
    is 2 u_s / u_w to the left of its start, heading backwards."""
    f = collision_avoidance.dynamics()
    us, uw = 2.0, 1.0
    x = _flow(f, [0, 0, 0], [us, uw], np.pi / uw, 20, 100)
    np.testing.assert_allclose(x, [0.0, 2 * us / uw, np.pi], atol=1e-9)


# ------------------------------------------------------------ one source for f


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_plant_and_mpc_share_the_dynamics(cfg, system):
    """The plant env steps ``model.discrete(plant_substeps)`` of the same f the MPC uses."""
    env = make_plant(cfg, system)
    mpc_model = make_mpc(cfg, system).model
    sys_cfg = cfg.system(system)
    rng = np.random.default_rng(1)
    env.reset(seed=3)
    F_plant = mpc_model.discrete(sys_cfg.plant_substeps)
    F_mpc = mpc_model.discrete(1)
    assert mpc_model.dt == env.model.dt == sys_cfg.dt
    for _ in range(5):
        x = env.x.copy()
        u = rng.uniform(mpc_model.u_lb, mpc_model.u_ub) * 0.3
        _, _, terminated, _, info = env.step(u.astype(np.float32))
        np.testing.assert_array_equal(info["x_next"], _num(F_plant(x, info["u"])))
        # the MPC's one-step RK4 is an approximation of the same flow, not a different model
        assert np.linalg.norm(_num(F_mpc(x, info["u"])) - info["x_next"]) < 1e-3
        # and the continuous f agrees pointwise
        np.testing.assert_array_equal(_num(env.model.f(x, u)), _num(mpc_model.f(x, u)))
        if terminated:
            break


def test_make_model_matches_the_system_modules(cfg):
    m = make_model(cfg, "cart_pendulum")
    x, u = np.array([0.2, -0.3, 0.4, 0.1]), np.array([1.5])
    np.testing.assert_array_equal(_num(m.f(x, u)), _num(cart_pendulum.dynamics(cfg.cart_pendulum)(x, u)))
    with pytest.raises(ValueError, match="unknown system"):
        make_model(cfg, "quadrotor")


def test_unicycle_value_function_features(cfg):
    """``goal`` features are ``[x, goal]`` (docs/design.md, section 3); ``reference`` ones are relative to the
    step's reference point, so translating position, reference and goal together leaves
    them unchanged while the heading passes through."""
    from dataclasses import replace

    x = np.array([1.0, -2.0, 0.3])
    tau, goal = np.array([0.5, -1.0]), np.array([6.0, 4.0])
    obstacles = np.zeros((1, cfg.collision_avoidance.n_obstacles, 3))
    p = collision_avoidance.pack_stage_parameters(tau[None], goal, obstacles)[0]
    z_goal = _num(collision_avoidance.model(replace(cfg.collision_avoidance, vf_features="goal")).z(x, p))
    np.testing.assert_allclose(z_goal, [1.0, -2.0, 0.3, 6.0, 4.0])

    model = collision_avoidance.model(replace(cfg.collision_avoidance, vf_features="reference"))
    z = _num(model.z(x, p))
    np.testing.assert_allclose(z, [0.5, -1.0, 0.3, 5.5, 5.0])
    shift = np.array([3.0, -7.0])
    p_shifted = collision_avoidance.pack_stage_parameters((tau + shift)[None], goal + shift, obstacles)[0]
    x_shifted = np.concatenate([x[:2] + shift, x[2:]])
    np.testing.assert_allclose(_num(model.z(x_shifted, p_shifted)), z, atol=1e-12)
