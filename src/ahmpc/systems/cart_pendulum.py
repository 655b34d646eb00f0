"""Cart-pendulum of paper eq. (10), the pole a uniform rod of half length ``l``.

State ``x = [eta, v, beta, omega]`` (m, m/s, rad, rad/s), ``beta = 0`` upright;
input ``u`` (N). Stage parameter ``p = [eta_r]`` (m).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ahmpc.config import CartPendulumConfig
from ahmpc.systems.base import SystemModel

STATE_NAMES = ("eta", "v", "beta", "omega")
INPUT_NAMES = ("force",)
FOUR_THIRDS = 4.0 / 3.0  # printed in eq. (10); the authors' code used 1 + 0.33


def dynamics(cfg: CartPendulumConfig) -> ca.Function:
    """Continuous dynamics, paper eq. (10) exactly (``M`` is the total mass)."""
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    m, M, l, g = cfg.m, cfg.M, cfg.l, cfg.g
    _, v, beta, omega = x[0], x[1], x[2], x[3]
    s, c = ca.sin(beta), ca.cos(beta)
    force = u[0] + m * l * omega**2 * s
    v_dot = (m * g * s * c - FOUR_THIRDS * force) / (m * c**2 - FOUR_THIRDS * M)
    omega_dot = (M * g * s - c * force) / (FOUR_THIRDS * M * l - m * l * c**2)
    return ca.Function("f_cart_pendulum", [x, u], [ca.vertcat(v, v_dot, omega, omega_dot)], ["x", "u"], ["xdot"])


def energies(cfg: CartPendulumConfig) -> ca.Function:
    """``(E_kin, E_pot)`` of cart and rod; ``E_kin + E_pot`` is conserved when ``u = 0``."""
    x = ca.SX.sym("x", 4)
    m, M, l, g = cfg.m, cfg.M, cfg.l, cfg.g
    v, beta, omega = x[1], x[2], x[3]
    e_kin = 0.5 * M * v**2 + m * l * v * omega * ca.cos(beta) + 2.0 / 3.0 * m * l**2 * omega**2
    e_pot = m * g * l * (ca.cos(beta) - 1.0)
    return ca.Function("energies", [x], [e_kin, e_pot], ["x"], ["e_kin", "e_pot"])


def cost_parts(cfg: CartPendulumConfig) -> ca.Function:
    """Stage-cost parts ``(E_kin - E_pot, tracking, input)``; their sum is ``l(x, u, p)``."""
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 1)
    e_kin, e_pot = energies(cfg)(x)
    tracking = cfg.position_weight * (x[0] - p[0]) ** 2
    effort = cfg.input_weight * u[0] ** 2
    return ca.Function("cost_parts", [x, u, p], [e_kin - e_pot, tracking, effort], ["x", "u", "p"],
                       ["energy", "tracking", "input"])


def model(cfg: CartPendulumConfig) -> SystemModel:
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 1)
    parts = cost_parts(cfg)(x, u, p)
    stage = ca.Function("l_cart_pendulum", [x, u, p], [parts[0] + parts[1] + parts[2]], ["x", "u", "p"], ["l"])
    empty = ca.Function("none", [x, p], [ca.SX(0, 1)], ["x", "p"], ["h"])
    z = ca.Function("z_cart_pendulum", [x, p], [ca.vertcat(x, p)], ["x", "p"], ["z"])
    big = np.inf
    return SystemModel(
        name="cart_pendulum",
        f=dynamics(cfg),
        dt=cfg.dt,
        x_lb=np.array([-cfg.eta_max, -big, -cfg.beta_max, -big]),
        x_ub=np.array([cfg.eta_max, big, cfg.beta_max, big]),
        u_lb=np.array([-cfg.u_max]),
        u_ub=np.array([cfg.u_max]),
        np_stage=1,
        stage_cost=stage,
        hard=empty,
        soft=empty,
        slack_weight=0.0,
        z=z,
        state_names=STATE_NAMES,
        input_names=INPUT_NAMES,
    )
