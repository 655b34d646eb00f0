"""Unicycle among disc obstacles (paper eq. 11, docs/design.md §1.2).

State ``x = [px, py, theta]`` (m, m, rad); input ``u = [u_s, u_w]`` (m/s, rad/s).
Stage parameter ``p = [tau_x, tau_y, goal_x, goal_y, (o_x, o_y, o_r) * n_obstacles]``:
the reference point, the goal and the *projected* obstacles at that prediction step.
"""

from __future__ import annotations

from functools import partial

import casadi as ca
import numpy as np

from ahmpc.config import CollisionAvoidanceConfig
from ahmpc.systems.base import SystemModel, rk4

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

    * ``goal``: ``[px, py, theta, gx, gy]`` (the paper's z = [x, p], docs/design.md §3);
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


def anchored_features(cfg: CollisionAvoidanceConfig) -> tuple[int, ...]:
    """The features the value-function fit anchors (``collision_avoidance.vf_anchor``).

    ``reference``: the position relative to the reference point, ``z[0:2] = pos - tau`` of the
    ``reference``, ``reference_time`` and ``heading`` features, get no linear term, so a
    diagonal ``V`` is smallest in position at the reference point (a fit with a free linear
    term may put that minimum metres away and park the vehicle short of the goal:
    ``docs/design_choices.md``, "Anchor"). The ``goal`` features have no
    reference point, so there it anchors nothing. ``none``: nothing anchored.
    """
    if cfg.vf_anchor == "reference" and cfg.vf_features != "goal":
        return (0, 1)
    return ()


DETOUR_CLEARANCE = 1.3  # detour waypoints lie this many soft radii from the obstacle's centre


def blocking_obstacle(pos: np.ndarray, target: np.ndarray, obstacles: np.ndarray, soft_factor: float) -> int:
    """Index of the obstacle (rows ``[o_x, o_y, o_r]``) whose soft disc (radius
    ``soft_factor * o_r``) comes nearest to the segment from ``pos`` to ``target``
    (negative: the segment enters the disc)."""
    d = target - pos
    t = np.clip((obstacles[:, :2] - pos) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
    nearest = pos + t[:, None] * d
    return int(np.argmin(np.linalg.norm(obstacles[:, :2] - nearest, axis=1) - soft_factor * obstacles[:, 2]))


def pursue(F: ca.Function, x0: np.ndarray, waypoints: list[np.ndarray], N: int, dt: float, us_max: float,
           uw_max: float, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """A dynamically consistent unicycle trajectory ``(X (N+1, 3), U (N, 2))`` through ``waypoints``.

    Pure pursuit with the MPC's own discrete model ``F``: turn toward the current waypoint at up to
    ``uw_max``, drive at ``us_max`` times the cosine of the heading error (no reversing; slower on
    the last leg so as to stop at the last waypoint); a waypoint counts as passed within ``reach``.
    """
    X = np.zeros((N + 1, 3))
    U = np.zeros((N, 2))
    X[0] = x0
    i = 0
    for k in range(N):
        x = X[k]
        while i < len(waypoints) - 1 and np.linalg.norm(waypoints[i] - x[:2]) < reach:
            i += 1
        d = waypoints[i] - x[:2]
        err = np.arctan2(d[1], d[0]) - x[2]
        err = (err + np.pi) % (2 * np.pi) - np.pi
        speed = us_max * max(np.cos(err), 0.0)
        if i == len(waypoints) - 1:
            speed = min(speed, np.linalg.norm(d) / dt)
        U[k] = [speed, np.clip(err / dt, -uw_max, uw_max)]
        X[k + 1] = np.asarray(F(x, U[k])).ravel()
    return X, U


def detour_guesses(x0: np.ndarray, P_stage: np.ndarray, N: int, *, F: ca.Function, cfg: CollisionAvoidanceConfig,
                   ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Initial guesses ``left`` and ``right`` for the multi-start MPC (``SystemModel.initial_guesses``).

    The way is the segment from the vehicle to the reference point ``tau_N`` of the last
    prediction step; the obstacle blocking it is :func:`blocking_obstacle` among the obstacles as
    projected for step ``N``. Each guess drives (:func:`pursue`) to a waypoint
    ``DETOUR_CLEARANCE`` soft radii beside that obstacle's centre, perpendicular to the way
    (left: counter-clockwise of it), then on to ``tau_N``.
    """
    if cfg.n_obstacles == 0:
        return []
    tau, _, obstacles = unpack_stage_parameters(P_stage[N], cfg.n_obstacles)
    pos, target = np.asarray(x0[:2], float), tau[0]
    o = obstacles[0, blocking_obstacle(pos, target, obstacles[0], cfg.soft_radius_factor)]
    way = target - pos
    if np.linalg.norm(way) < 1e-9:  # at the reference point: pass the obstacle across the line to it
        way = o[:2] - pos
    normal = np.array([-way[1], way[0]]) / max(np.linalg.norm(way), 1e-12)
    offset = DETOUR_CLEARANCE * cfg.soft_radius_factor * o[2]
    reach = max(cfg.us_max * cfg.dt, 0.5 * o[2])
    return [(side, *pursue(F, x0, [o[:2] + sign * offset * normal, target], N, cfg.dt, cfg.us_max, cfg.uw_max, reach))
            for side, sign in (("left", 1.0), ("right", -1.0))]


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
    f = dynamics()
    return SystemModel(
        name="collision_avoidance",
        f=f,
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
        stall_inputs=(0,),  # speed 0: the vehicle stands still (turning in place or not)
        vf_anchor=anchored_features(cfg),
        initial_guesses=partial(detour_guesses, F=rk4(f, cfg.dt, 1, "F_collision_avoidance_guess"), cfg=cfg),
    )
