"""Multi-start MPC (``SolverConfig.starts``, :mod:`ahmpc.mpc.multistart`).

* Two known local minima: a point (single integrator) passes a disc obstacle on the straight
  line to an off-centre goal; passing on the goal's side (left) is cheaper than the other
  (right). Warm-started from the right-hand detour, the single start stays right; the
  multi-start, given the left and right guesses, keeps the lower (left) solution, whose
  objective equals the lower of the two solves started from each guess alone.
* ``starts: 1`` is the single warm-started solve of before: one solver call from the shifted
  warm start, and, with ``starts_mode: stall``, the unicycle closed loop is bit-identical to
  ``starts: 1`` while no solve stalls.
* The record counts every start: ``starts_tried``, ``iterations`` (the sum over starts) and
  ``solve_time_s`` (at least the summed solver wall times of every start).
* The stall test of ``starts_mode: stall`` (``u0 ~ 0``), the unicycle's detour guesses and the
  config validation; the known stall of issue 11 (unicycle test episode 4, N = 20) is fixed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ahmpc.agents import FixedHorizon
from ahmpc.config import ConfigError, SolverConfig, config_from_dict, to_dict, with_solver_options
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.mpc import MPC, WarmStart, make_mpc
from ahmpc.mpc.controller import _shift_g, _shift_w
from ahmpc.mpc.multistart import extra_starts, stalled
from ahmpc.rollout.episode_sets import load_test_set
from ahmpc.rollout.records import Records
from ahmpc.rollout.runner import closed_loop
from ahmpc.systems import collision_avoidance
from ahmpc.systems.base import SystemModel

N = 25
DT = 0.2
START = np.array([0.0, 0.0])
GOAL = np.array([4.0, 0.3])  # off the line through the obstacle: passing left (y > 0) is cheaper
OBSTACLE = np.array([2.0, 0.0, 0.6])  # x, y, r
WAYPOINT_Y = 1.0  # the guesses pass the obstacle at (2, +-1)


def _guess(side: float) -> tuple[np.ndarray, np.ndarray]:
    """Straight legs start -> (2, side * WAYPOINT_Y) -> goal, at constant speed, with U = dX / dt."""
    corners = np.array([START, [OBSTACLE[0], side * WAYPOINT_Y], GOAL])
    legs = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    s = np.linspace(0.0, legs.sum(), N + 1)
    X = np.stack([np.interp(s, np.r_[0.0, np.cumsum(legs)], corners[:, i]) for i in range(2)], axis=1)
    return X, np.diff(X, axis=0) / DT


def _point_model(guesses: bool = True) -> SystemModel:
    """``x+ = x + dt u``, ``|u_i| <= 1.5``; stage cost ``|x - goal|^2``; one hard disc constraint."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 2), ca.SX.sym("p", 5)  # p = [goal (2), obstacle (3)]
    return SystemModel(
        name="point", f=ca.Function("f", [x, u], [u]), dt=DT,
        x_lb=np.full(2, -np.inf), x_ub=np.full(2, np.inf), u_lb=np.full(2, -1.5), u_ub=np.full(2, 1.5), np_stage=5,
        stage_cost=ca.Function("l", [x, u, p], [ca.sumsqr(x - p[0:2])]),
        hard=ca.Function("h", [x, p], [ca.sumsqr(x - p[2:4]) - p[4] ** 2]),
        soft=ca.Function("s", [x, p], [ca.SX(0, 1)]), slack_weight=0.0,
        z=ca.Function("z", [x, p], [x]),
        initial_guesses=(lambda x0, P, n: [(name, *_guess(side)) for name, side in (("left", 1.0), ("right", -1.0))])
        if guesses else None,
    )


def _point_mpc(starts: int, mode: str = "always") -> MPC:
    cfg = SolverConfig(solver="fatrop", fallback="none", input_change_weight=0.0, max_iter=200, tol=1e-8, jit=False,
                       starts=starts, starts_mode=mode)
    return MPC(_point_model(), cfg, gamma=1.0, horizon_max=N)


P_STAGE = np.tile(np.r_[GOAL, OBSTACLE], (N + 1, 1))


def _warm_from(mpc: MPC, X: np.ndarray, U: np.ndarray) -> WarmStart:
    ocp = mpc.ocp(N)
    w = np.zeros(ocp.nw)
    w[ocp.idx_x], w[ocp.idx_u] = X, U
    return WarmStart(N, w, np.zeros(ocp.ng), np.zeros(ocp.nw))


def _solve(mpc: MPC, warm: WarmStart):
    return mpc.solve(N, START, np.zeros(2), P_STAGE, warm=warm, shift=0)[0]


def _side(record) -> float:
    """Lateral position of the prediction where it passes the obstacle."""
    return float(record.x_pred[np.argmin(np.abs(record.x_pred[:, 0] - OBSTACLE[0])), 1])


def test_point_problem_has_two_local_minima():
    """The test problem is what it claims: from each guess alone the solver converges to a
    feasible solution on that side, and the left one is cheaper."""
    single = _point_mpc(1)
    left, right = (_solve(single, _warm_from(single, *_guess(s))) for s in (1.0, -1.0))
    assert left.success and right.success
    assert _side(left) > 0.5 * OBSTACLE[2] and _side(right) < -0.5 * OBSTACLE[2]
    assert left.cost < right.cost - 0.5
    for rec in (left, right):  # feasible
        assert np.linalg.norm(rec.x_pred[1:] - OBSTACLE[:2], axis=1).min() >= OBSTACLE[2] - 1e-6


def test_multistart_finds_the_lower_minimum_the_single_start_misses():
    single, multi = _point_mpc(1), _point_mpc(3)
    right = _guess(-1.0)
    stuck = _solve(single, _warm_from(single, *right))
    best = _solve(multi, _warm_from(multi, *right))
    assert stuck.starts_tried == 1 and stuck.start == "warm" and _side(stuck) < 0  # stays in the worse minimum
    assert best.success and best.starts_tried == 3 and best.start == "left" and _side(best) > 0
    left_alone = _solve(single, _warm_from(single, *_guess(1.0)))
    np.testing.assert_allclose(best.cost, left_alone.cost, rtol=1e-9)  # the lower of the two minima
    assert best.cost < stuck.cost - 0.5
    # what the record reports is the objective of the plan it returns
    ocp = multi.ocp(N)
    w = np.zeros(ocp.nw)
    w[ocp.idx_x], w[ocp.idx_u] = best.x_pred, best.u_pred
    np.testing.assert_allclose(multi.cost_of(N, w, START, np.zeros(2), P_STAGE), best.cost, rtol=1e-9)


def test_starts_limits_the_guesses_in_their_order():
    """``starts: 2``: warm start and the system's first guess (left) only; the cold start last."""
    mpc = _point_mpc(2)
    rec = _solve(mpc, _warm_from(mpc, *_guess(-1.0)))
    assert rec.starts_tried == 2 and rec.start == "left"
    names = [name for name, _ in extra_starts(mpc.model, mpc.ocp(N), START, P_STAGE, np.zeros(mpc.ocp(N).nw), True)]
    assert names == ["left", "right", "cold"]
    assert [n for n, _ in extra_starts(mpc.model, mpc.ocp(N), START, P_STAGE, np.zeros(mpc.ocp(N).nw), False)] == ["left", "right"]


class _TimedSolver:
    """Wraps a solver; keeps the wall time and iterations the solver reports for every call."""

    def __init__(self, solver):
        self.solver, self.times, self.iterations = solver, [], []

    def __call__(self, **kwargs):
        out = self.solver(**kwargs)
        self.times.append(self.solver.stats()["t_wall_total"])
        self.iterations.append(self.solver.stats()["iter_count"])
        return out

    def stats(self):
        return self.solver.stats()


def test_record_counts_every_start():
    mpc = _point_mpc(4)  # warm, left, right, cold
    warm = _warm_from(mpc, *_guess(-1.0))
    timed = _TimedSolver(mpc.ocp(N).solvers["primary"])
    mpc.ocp(N).solvers["primary"] = timed
    rec = _solve(mpc, warm)
    assert rec.starts_tried == 4 == len(timed.times)
    assert rec.iterations == sum(timed.iterations)
    assert rec.solve_time_s >= sum(timed.times)  # the whole call, every start included
    assert rec.solver_time_s in timed.times  # the used start's own solver time


def test_stall_mode_solves_extra_starts_only_after_a_stall():
    mpc = _point_mpc(3, "stall")
    moving = _solve(mpc, _warm_from(mpc, *_guess(-1.0)))
    assert moving.starts_tried == 1 and moving.start == "warm"  # u0 != 0: no extra start
    # at the goal the optimal input is 0: a stall by the definition, so the extra starts run
    at_goal = mpc.solve(N, GOAL, np.zeros(2), P_STAGE)[0]
    assert np.all(np.abs(at_goal.u0) <= 1e-3 * 1.5)
    assert at_goal.starts_tried == 3  # cold first solve + left + right (no second cold start)
    ocp = mpc.ocp(N)
    w = np.zeros(ocp.nw)
    w[ocp.idx_u[0]] = [1.4e-3, -1.4e-3]  # within stall_tol = 1e-3 of |u| <= 1.5
    assert stalled(mpc.model, mpc.cfg, w, ocp)
    w[ocp.idx_u[0, 1]] = 1.6e-3
    assert not stalled(mpc.model, mpc.cfg, w, ocp)


def test_unicycle_stall_is_standing_still(cfg):
    """The unicycle's stall input is its speed: standing still while turning in place is a
    stall, driving straight (turn rate 0) is not."""
    mpc = make_mpc(cfg, "collision_avoidance")
    ocp = mpc.ocp(5)
    w = np.zeros(ocp.nw)
    w[ocp.idx_u[0]] = [0.0, 0.5]
    assert stalled(mpc.model, mpc.cfg, w, ocp)
    w[ocp.idx_u[0]] = [0.01 * cfg.collision_avoidance.us_max, 0.0]
    assert not stalled(mpc.model, mpc.cfg, w, ocp)


def test_single_start_is_one_solve_from_the_shifted_warm_start(cfg):
    """``starts: 1`` solves once from the shifted warm start, as before."""
    cfg = with_solver_options(cfg, ["collision_avoidance"], starts=1)
    mpc = make_mpc(cfg, "collision_avoidance")
    env = make_horizon_env(cfg, "collision_avoidance", mpc=mpc)
    env.reset(options={"episode": env.plant.sample_episode(np.random.default_rng(0))})
    env.step_horizon(10)
    warm, x0, u_prev = env.warm, env.plant.x.copy(), env.u_prev.copy()
    P = env.plant.mpc_parameters(12)
    rec, new_warm = mpc.solve(12, x0, u_prev, P, None, warm)
    o, n = mpc.ocp(10), mpc.ocp(12)
    w0 = _shift_w(warm.w, o, n, 1, mpc.initial_guess(n, x0))
    w0[n.idx_x[0]] = x0
    direct = n.solvers["primary"](x0=w0, p=n.pack_parameters(x0, u_prev, P, np.zeros(n.n_theta)),
                                  lam_x0=_shift_w(warm.lam_x, o, n, 1, np.zeros(n.nw)), lam_g0=_shift_g(warm.lam_g, o, n, 1))
    assert rec.starts_tried == 1 and rec.start == "warm"
    np.testing.assert_array_equal(new_warm.w, direct["x"])
    assert rec.cost == direct["f"]


def _unicycle_run(cfg, episode, N, steps=None, **changes):
    env = make_horizon_env(with_solver_options(cfg, ["collision_avoidance"], **changes), "collision_avoidance")
    out = []
    for s in closed_loop(env, FixedHorizon(N), episodes=[episode]):
        out.append(s)
        if steps is not None and len(out) >= steps:
            break
    return out


def test_stall_mode_is_bit_identical_while_nothing_stalls(cfg):
    episode = make_horizon_env(cfg, "collision_avoidance").plant.sample_episode(np.random.default_rng(1))
    base = _unicycle_run(cfg, episode, 10, steps=25, starts=1)
    multi = _unicycle_run(cfg, episode, 10, steps=25, starts=4, starts_mode="stall")
    assert all(s.record.starts_tried == 1 for s in multi)  # nothing stalled in these steps
    for a, b in zip(base, multi, strict=True):
        np.testing.assert_array_equal(a.info["x"], b.info["x"])
        np.testing.assert_array_equal(a.record.u_pred, b.record.u_pred)
        assert a.info["cost_total"] == b.info["cost_total"]


def test_known_unicycle_stall_is_fixed(cfg):
    """Issue 11: unicycle test episode 4, N = 20, no value function, stalls with u0 = 0 (objective
    288.1) from about step 85; the stall-triggered multi-start reaches the goal."""
    root = Path(__file__).resolve().parents[1]
    test_set = load_test_set(Records(root).test_set("collision_avoidance"), "collision_avoidance")
    single = _unicycle_run(cfg, test_set[4], 20, steps=95, starts=1)
    stuck = single[90].record
    assert stuck.success and np.allclose(stuck.u0, 0.0, atol=1e-9)
    multi = _unicycle_run(cfg, test_set[4], 20, starts=4, starts_mode="stall")
    assert multi[-1].info["goal_reached"] and len(multi) < 90
    assert any(s.record.start in ("left", "right") for s in multi)


def test_unicycle_detours_pass_the_blocking_obstacle_on_both_sides(cfg):
    """The detour guesses are dynamically consistent and pass the obstacle on the straight way
    to the reference on opposite sides, outside its soft radius."""
    ca_cfg = dataclasses.replace(cfg.collision_avoidance, n_obstacles=2)
    model = collision_avoidance.model(ca_cfg)
    F = model.discrete(1)
    x0 = np.array([0.0, 0.0, 0.0])
    obstacles = np.array([[2.0, 0.0, 0.4], [0.0, 5.0, 0.4]])  # the first blocks the way, the second does not
    P = collision_avoidance.pack_stage_parameters(np.tile([4.0, 0.0], (21, 1)), np.array([4.0, 0.0]),
                                                  np.broadcast_to(obstacles, (21, 2, 3)))
    guesses = dict((name, (X, U)) for name, X, U in model.initial_guesses(x0, P, 20))
    assert set(guesses) == {"left", "right"}
    for name, (X, U) in guesses.items():
        assert X.shape == (21, 3) and U.shape == (20, 2)
        np.testing.assert_array_equal(X[0], x0)
        for k in range(20):
            np.testing.assert_allclose(X[k + 1], np.asarray(F(X[k], U[k])).ravel(), atol=1e-12)
        assert np.all(U >= model.u_lb - 1e-12) and np.all(U <= model.u_ub + 1e-12)
        passing = X[np.argmin(np.abs(X[:, 0] - 2.0)), 1]
        assert (passing > 0) == (name == "left")
        assert np.linalg.norm(X[:, :2] - obstacles[0, :2], axis=1).min() > ca_cfg.soft_radius_factor * 0.4


def test_starts_are_validated(cfg):
    data = to_dict(cfg)
    data["mpc"]["collision_avoidance"]["starts"] = 0
    with pytest.raises(ConfigError, match=r"mpc\.collision_avoidance\.starts"):
        config_from_dict(data)
    data["mpc"]["collision_avoidance"]["starts"] = 2
    data["mpc"]["collision_avoidance"]["starts_mode"] = "sometimes"
    with pytest.raises(ConfigError, match=r"mpc\.collision_avoidance\.starts_mode"):
        config_from_dict(data)
