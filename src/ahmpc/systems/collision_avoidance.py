"""Unicycle among disc obstacles (paper eq. 11, SPEC 1.2).

State ``x = [px, py, theta]`` (m, m, rad); input ``u = [u_s, u_w]`` (m/s, rad/s).
Stage parameter ``p = [tau_x, tau_y, goal_x, goal_y, (o_x, o_y, o_r) * n_obstacles]``:
the reference point, the goal and the *projected* obstacles at that prediction step.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ahmpc.config import CollisionAvoidanceConfig
from ahmpc.systems.base import SystemModel

STATE_NAMES = ("px", "py", "theta")
INPUT_NAMES = ("speed", "turn_rate")


def dynamics() -> ca.Function:
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    theta = x[2]
    xdot = ca.vertcat(u[0] * ca.cos(theta), u[0] * ca.sin(theta), u[1])
    return ca.Function("f_unicycle", [x, u], [xdot], ["x", "u"], ["xdot"])


def stage_parameter_size(n_obstacles: int) -> int:
    return 4 + 3 * n_obstacles


def unpack_stage_parameters(P: np.ndarray, n_obstacles: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`pack_stage_parameters`: ``(tau (K, 2), goal (K, 2), obstacles (K, n, 3))``."""
    P = np.atleast_2d(P)
    return P[:, 0:2], P[:, 2:4], P[:, 4:].reshape(P.shape[0], n_obstacles, 3)


def pack_stage_parameters(tau: np.ndarray, goal: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """Stack per-step parameters: ``tau`` (K, 2), ``goal`` (2,), ``obstacles`` (K, n, 3) -> (K, np)."""
    K = tau.shape[0]
    return np.hstack([tau, np.broadcast_to(goal, (K, 2)), obstacles.reshape(K, -1)])


def model(cfg: CollisionAvoidanceConfig) -> SystemModel:
    n = cfg.n_obstacles
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", stage_parameter_size(n))
    pos = x[0:2]
    stage = ca.Function("l_unicycle", [x, u, p], [ca.sumsqr(pos - p[0:2])], ["x", "u", "p"], ["l"])
    hard, soft = [], []
    for j in range(n):
        o = p[4 + 3 * j: 7 + 3 * j]
        d2 = ca.sumsqr(pos - o[0:2])
        hard.append(d2 - o[2] ** 2)  # dist >= r_hat, written squared (smooth)
        # dist >= factor * r_hat, softened; the tiny epsilon keeps the sqrt differentiable
        soft.append(ca.sqrt(d2 + 1e-9) - cfg.soft_radius_factor * o[2])
    hard_f = ca.Function("hard", [x, p], [ca.vertcat(*hard) if hard else ca.SX(0, 1)], ["x", "p"], ["h"])
    soft_f = ca.Function("soft", [x, p], [ca.vertcat(*soft) if soft else ca.SX(0, 1)], ["x", "p"], ["h"])
    if cfg.vf_features == "goal":  # SPEC 3: z = [x, goal]
        z_expr = ca.vertcat(x, p[2:4])
    else:  # "reference": position and goal relative to the reference point tau of the step
        z_expr = ca.vertcat(pos - p[0:2], x[2], p[2:4] - p[0:2])
    z = ca.Function("z_unicycle", [x, p], [z_expr], ["x", "p"], ["z"])
    big = np.inf
    return SystemModel(
        name="collision_avoidance",
        f=dynamics(),
        dt=cfg.dt,
        x_lb=np.array([-big, -big, -big]),
        x_ub=np.array([big, big, big]),
        u_lb=np.array([0.0, -cfg.uw_max]),
        u_ub=np.array([cfg.us_max, cfg.uw_max]),
        np_stage=stage_parameter_size(n),
        stage_cost=stage,
        hard=hard_f,
        soft=soft_f,
        slack_weight=cfg.slack_weight,
        z=z,
        state_names=STATE_NAMES,
        input_names=INPUT_NAMES,
    )
