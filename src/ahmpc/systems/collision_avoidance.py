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


# keeps the square roots of the features differentiable where their argument vanishes (m^2)
_SQRT_EPS = 1e-9


def features(cfg: CollisionAvoidanceConfig, x: ca.SX, p: ca.SX) -> ca.SX:
    """Value-function input ``z(x, p)`` for ``cfg.vf_features`` (``params.yaml`` lists them).

    A function of the state and the stage parameter only, so that it is the MPC's terminal cost
    input at the last prediction step as well as the label input of the closed loop:

    * ``goal``: ``[px, py, theta, gx, gy]`` (SPEC 3);
    * ``reference``: ``[px - tx, py - ty, theta, gx - tx, gy - ty]``, relative to the reference
      point ``tau`` the stage cost measures against;
    * ``reference_time``: ``reference`` plus the time-to-go of the reference,
      ``|g - tau| / ref_step * dt`` (s): the reference advances ``ref_step`` per step on a
      straight line and stops at the goal, so its distance to the goal counts its remaining steps;
    * ``heading``: ``[px - tx, py - ty, gx - tx, gy - ty, cos e, sin e]`` with ``e`` the angle
      from the heading ``theta`` to the direction of the goal, computed without ``atan2``:
      ``cos e = (c, s) . d / |d|``, ``sin e = (c, s) x d / |d|`` with ``d = g - pos`` and
      ``(c, s) = (cos theta, sin theta)``.
    """
    pos, tau, goal = x[0:2], p[0:2], p[2:4]
    kind = cfg.vf_features
    if kind == "goal":
        return ca.vertcat(x, goal)
    rel = ca.vertcat(pos - tau, x[2], goal - tau)
    if kind == "reference":
        return rel
    if kind == "reference_time":
        return ca.vertcat(rel, ca.sqrt(ca.sumsqr(goal - tau) + _SQRT_EPS) / cfg.ref_step * cfg.dt)
    if kind == "heading":
        d = goal - pos
        dist = ca.sqrt(ca.sumsqr(d) + _SQRT_EPS)
        c, s = ca.cos(x[2]), ca.sin(x[2])
        return ca.vertcat(pos - tau, goal - tau, (c * d[0] + s * d[1]) / dist, (c * d[1] - s * d[0]) / dist)
    raise ValueError(f"collision_avoidance.vf_features: unknown feature set {kind!r}")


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
    z = ca.Function("z_unicycle", [x, p], [features(cfg, x, p)], ["x", "p"], ["z"])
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
