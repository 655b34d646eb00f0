"""The value-function design options (issue 11): fit quality, features, Polyak, violations, offline fit.

Every option is a parameter (``value_function.*``, ``collision_avoidance.vf_features``); these
tests check what each one must do, with known answers where there is one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
import scipy.linalg

from ahmpc.agents import FixedHorizon
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.rollout.runner import closed_loop

from ahmpc.collect import collect_fixed_horizon, fit_stored, frame_arrays
from ahmpc.config import ConfigError, ValueFunctionConfig, config_from_dict, load_config, to_dict, with_solver_options
from ahmpc.systems import collision_avoidance
from ahmpc.value_function import QuadraticValueFunction, ValueFunctionLearner, fit_quadratic, n_step_targets, polyak_average


def _vcfg(**kw) -> ValueFunctionConfig:
    base = dict(n_step=32, refit_every=10**6, iterations=3, ridge=1e-8, min_samples=1, solver="CLARABEL",
                structure="full", fit_mode="joint", polyak=1.0, violation="none", lower_bound="none")
    base.update(kw)
    return ValueFunctionConfig(**base)


# ------------------------------------------------------------------------------------------
# The fit recovers a known cost-to-go: discounted LQR
# ------------------------------------------------------------------------------------------


def _discounted_lqr(A, B, Q, R, gamma):
    """P and K of the discounted LQR problem: the DARE of (sqrt(gamma) A, sqrt(gamma) B)."""
    P = scipy.linalg.solve_discrete_are(np.sqrt(gamma) * A, np.sqrt(gamma) * B, Q, R)
    K = gamma * np.linalg.solve(R + gamma * B.T @ P @ B, B.T @ P @ A)
    return P, K


@pytest.mark.parametrize("structure", ["full", "diagonal"])
def test_fit_recovers_discounted_lqr_value_from_closed_loop_data(structure: str) -> None:
    # Double integrator under its discounted-LQR feedback; the value of that closed loop is
    # V(x) = x' P x with P from the discounted Riccati equation. Episodes of 30 steps end in a
    # time-out, so the targets bootstrap and fitted value iteration must converge to P.
    dt, gamma = 0.1, 0.95
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.0], [dt]])
    Q = np.diag([1.0, 0.5])
    R = np.array([[0.1]])
    P_true, K = _discounted_lqr(A, B, Q, R, gamma)
    # the closed loop's own value (a Lyapunov equation) is the DARE solution: a check of the helper
    Acl = A - B @ K
    np.testing.assert_allclose(scipy.linalg.solve_discrete_lyapunov(np.sqrt(gamma) * Acl.T, Q + K.T @ R @ K),
                               P_true, rtol=1e-8)
    learner = ValueFunctionLearner(2, _vcfg(iterations=40, n_step=30, structure=structure), gamma)
    rng = np.random.default_rng(0)
    for _ in range(40):
        x = rng.normal(size=2) * 2.0
        for k in range(30):
            u = -K @ x
            x_next = A @ x + B @ u
            learner.add(x, x @ Q @ x + u @ R @ u, x_next, terminated=False, episode_end=k == 29)
            x = x_next
    vf = learner.fit()
    if structure == "full":  # the true P has cross terms: recovered
        np.testing.assert_allclose(vf.P, P_true, rtol=2e-3)
        assert np.max(np.abs(vf.q)) < 1e-3 * np.max(np.abs(P_true)) and abs(vf.c) < 1e-3
    else:  # diagonal: the cross terms are zero by construction, whatever the data
        assert vf.P[0, 1] == 0.0 and vf.P[1, 0] == 0.0
        assert np.all(np.diag(vf.P) >= 0)


def test_diagonal_structure_recovers_a_diagonal_quadratic_and_drops_cross_terms() -> None:
    rng = np.random.default_rng(3)
    z = rng.normal(size=(400, 3)) * [1.0, 3.0, 0.2] + [0.5, -1.0, 2.0]
    P = np.diag([2.0, 0.5, 0.0])
    q, c = np.array([1.0, -2.0, 0.3]), 4.0
    y = np.einsum("ni,ij,nj->n", z, P, z) + z @ q + c
    vf = fit_quadratic(z, y, ridge=0.0, structure="diagonal")
    np.testing.assert_allclose(vf.P, P, atol=1e-7)
    np.testing.assert_allclose(vf.q, q, atol=1e-6)
    assert vf.c == pytest.approx(c, abs=1e-6)
    # a target with a cross term: the diagonal fit keeps P diagonal and PSD; the full fit does not need to
    y2 = y + 3.0 * z[:, 0] * z[:, 1]
    vd = fit_quadratic(z, y2, ridge=0.0, structure="diagonal")
    assert np.count_nonzero(vd.P - np.diag(np.diag(vd.P))) == 0 and np.all(np.diag(vd.P) >= 0)
    assert abs(fit_quadratic(z, y2, ridge=0.0).P[0, 1]) > 1.0
    with pytest.raises(ValueError, match="structure"):
        fit_quadratic(z, y, structure="banded")


# ------------------------------------------------------------------------------------------
# Lower bound: V >= 0 everywhere, a known quadratic recovered
# ------------------------------------------------------------------------------------------


def _smallest_value(vf: QuadraticValueFunction) -> float:
    """``min_z V(z)`` by linear algebra: ``-inf`` if some direction of ``P``'s null space has a
    linear term, else ``c - q' P^+ q / 4``."""
    w, U = np.linalg.eigh(vf.P)
    flat = w <= 1e-9 * max(1.0, float(np.abs(w).max()))
    qu = U.T @ vf.q
    if np.any(np.abs(qu[flat]) > 1e-6 * max(1.0, float(np.abs(vf.q).max()))):
        return -np.inf
    return float(vf.c - np.sum(qu[~flat] ** 2 / (4.0 * w[~flat])))


@pytest.mark.parametrize("structure", ["full", "diagonal"])
def test_zero_lower_bound_turns_a_fit_unbounded_below_into_a_nonnegative_one(structure: str) -> None:
    # Nonnegative targets that grow linearly along z0 on the data (y = 5 + 2 z0 with z0 in [0, 1]),
    # the shape of a cost-to-go seen only on one side of its minimum: the free fit is the line,
    # which falls without bound off the data (or, with a curvature of 1e-8, to -1e7); with the
    # bound V >= 0 holds for every z.
    rng = np.random.default_rng(5)
    z = np.column_stack([rng.uniform(0.0, 1.0, 300), rng.normal(size=300)])
    y = 5.0 + 2.0 * z[:, 0] + 0.5 * z[:, 1] ** 2
    free = fit_quadratic(z, y, ridge=0.0, structure=structure)
    assert _smallest_value(free) < -1e3 * y.max() and free.P[0, 0] == pytest.approx(0.0, abs=1e-6)
    bounded = fit_quadratic(z, y, ridge=0.0, structure=structure, lower_bound="zero")
    low = _smallest_value(bounded)
    assert np.isfinite(low) and low >= -1e-9
    # exactly PSD homogenised matrix (what the MPC's terminal cost relies on), and P stays diagonal
    from ahmpc.value_function import homogenised
    assert np.linalg.eigvalsh(homogenised(bounded.P, bounded.q, bounded.c))[0] >= -1e-9 * max(1.0, abs(bounded.c))
    if structure == "diagonal":
        assert np.count_nonzero(bounded.P - np.diag(np.diag(bounded.P))) == 0
    # the bound costs fit on the data, but only a little here: the residual stays small
    assert np.sqrt(np.mean((bounded(z) - y) ** 2)) < 0.5 * y.std()


@pytest.mark.parametrize("structure", ["full", "diagonal"])
def test_zero_lower_bound_recovers_a_nonnegative_quadratic_exactly(structure: str) -> None:
    # a target that already is >= 0 everywhere (minimum 0.7 at z*) is unchanged by the bound
    rng = np.random.default_rng(6)
    z = rng.normal(size=(400, 3)) * [1.0, 2.0, 0.5]
    P = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.0], [0.0, 0.0, 0.5]]) if structure == "full" else np.diag([2.0, 1.0, 0.5])
    z_star = np.array([0.4, -1.0, 2.0])
    y = np.einsum("ni,ij,nj->n", z - z_star, P, z - z_star) + 0.7
    vf = fit_quadratic(z, y, ridge=0.0, structure=structure, lower_bound="zero")
    np.testing.assert_allclose(vf.P, P, atol=1e-5)
    np.testing.assert_allclose(vf.q, -2.0 * P @ z_star, atol=1e-4)
    assert _smallest_value(vf) == pytest.approx(0.7, abs=1e-4)
    with pytest.raises(ValueError, match="lower_bound"):
        fit_quadratic(z, y, lower_bound="positive")


@pytest.mark.parametrize("structure", ["full", "diagonal"])
def test_anchored_nonnegative_fit_is_nonnegative_to_rounding(structure: str) -> None:
    # Targets below zero in part of the data, so the bound V >= 0 is active, and an anchor on
    # z0, z1. Resetting q[0], q[1] to exactly 0 after the solve moves V's minimum off the
    # projected solution by the solver's tolerance: before the repair these fits (full P) had a
    # homogenised matrix with smallest eigenvalue -2e-10 .. -3e-9 (seeds 20-29), 1e5 times
    # rounding; now it is PSD to rounding and the anchor still holds exactly.
    from ahmpc.value_function import homogenised
    for seed in range(20, 30):
        rng = np.random.default_rng(seed)
        z = rng.normal(size=(400, 4)) * [1.0, 2.0, 0.5, 1.0] + [0.3, -1.0, 2.0, 0.5]
        y = (z[:, 0] - 0.5) ** 2 + 0.3 * z[:, 1] * z[:, 2] + z[:, 3] - 1.0 + 0.1 * rng.normal(size=400)
        vf = fit_quadratic(z, y, structure=structure, anchor=(0, 1), lower_bound="zero")
        H = homogenised(vf.P, vf.q, vf.c)
        assert np.linalg.eigvalsh(H)[0] >= -1e-14 * np.linalg.norm(H), seed  # rounding
        assert vf.q[0] == 0.0 and vf.q[1] == 0.0
        if structure == "diagonal":
            assert np.count_nonzero(vf.P - np.diag(np.diag(vf.P))) == 0


def test_raising_to_nonnegative_is_the_smallest_identity_shift_and_leaves_a_valid_fit_alone() -> None:
    from ahmpc.value_function import _raised_to_nonnegative, homogenised
    # V = z0^2 + z1^2 + 2 z1 + c: minimum c - 1 at z = (0, -1); with c = 1 - 1e-9 it is -1e-9
    P, q = np.eye(2), np.array([0.0, 2.0])
    P2, c2 = _raised_to_nonnegative(P, q, 1.0 - 1e-9)
    lam_before = np.linalg.eigvalsh(homogenised(P, q, 1.0 - 1e-9))[0]
    d = c2 - (1.0 - 1e-9)
    assert lam_before < 0 and d == pytest.approx(-lam_before, rel=1e-5)  # the smallest shift, plus rounding
    np.testing.assert_array_equal(P2, P + d * np.eye(2))
    assert np.linalg.eigvalsh(homogenised(P2, q, c2))[0] >= 0.0
    P3, c3 = _raised_to_nonnegative(P, q, 1.5)  # already nonnegative: the same objects back
    assert P3 is P and c3 == 1.5


def test_the_learner_fits_with_its_configured_lower_bound() -> None:
    rng = np.random.default_rng(7)
    free, bounded = (ValueFunctionLearner(1, _vcfg(n_step=1, lower_bound=b), 0.5) for b in ("none", "zero"))
    for _ in range(200):  # costs rising along z on z > 0 only, with a next state that moves right
        z = rng.uniform(0.0, 1.0, size=1)
        for learner in (free, bounded):
            learner.add(z, 1.0 + 3.0 * z[0], z + 0.1, False, False)
    assert _smallest_value(free.fit()) < -1e3
    assert _smallest_value(bounded.fit()) >= -1e-9


# ------------------------------------------------------------------------------------------
# Unicycle features: the value decreases toward the goal along a straight reference
# ------------------------------------------------------------------------------------------


def _unicycle_episode(cfg, model, F, rng):
    """A pursuit controller along a straight reference (no obstacles): (x, p) per step, l, ends."""
    ca = cfg.collision_avoidance
    heading = np.deg2rad(rng.uniform(-ca.ref_heading_max_deg, ca.ref_heading_max_deg))
    length = int(rng.integers(ca.ref_length_min, ca.ref_length_max + 1))
    d = np.array([np.cos(heading), np.sin(heading)])
    start = rng.uniform(-5, 5, size=2)
    goal = start + length * ca.ref_step * d
    x = np.array([*(start + rng.normal(size=2)), heading + rng.uniform(-1, 1)])
    rows = []
    for t in range(ca.max_steps):
        tau = start + min(t, length) * ca.ref_step * d
        p = collision_avoidance.pack_stage_parameters(tau[None], goal, np.zeros((1, 0, 3)))[0]
        e = tau - x[:2]
        bearing = np.arctan2(e[1], e[0])
        turn = np.clip(4.0 * np.angle(np.exp(1j * (bearing - x[2]))), -ca.uw_max, ca.uw_max)
        u = np.array([np.clip(2.0 * np.linalg.norm(e), 0.0, ca.us_max), turn])
        l = float(model.stage_cost(x, u, p))
        x_next = np.asarray(F(x, u)).ravel()
        tau_next = start + min(t + 1, length) * ca.ref_step * d
        p_next = collision_avoidance.pack_stage_parameters(tau_next[None], goal, np.zeros((1, 0, 3)))[0]
        done = np.linalg.norm(x_next[:2] - goal) <= ca.goal_tolerance
        rows.append((x, p, l, x_next, p_next, done, t == ca.max_steps - 1))
        x = x_next
        if done:
            break
    return rows, start, goal, d, length


@pytest.mark.parametrize("features", ["goal", "reference", "reference_time", "heading"])
def test_unicycle_value_decreases_toward_the_goal_along_a_straight_reference(cfg, features: str) -> None:
    ca = dataclasses.replace(cfg.collision_avoidance, n_obstacles=0, vf_features=features)
    ucfg = dataclasses.replace(cfg, collision_avoidance=ca)
    model = collision_avoidance.model(ca)
    F = model.discrete(ca.plant_substeps)
    learner = ValueFunctionLearner(model.nz, _vcfg(), cfg.mpc.gamma)
    rng = np.random.default_rng(7)
    for _ in range(60):
        rows, *_ = _unicycle_episode(ucfg, model, F, rng)
        for x, p, l, x_next, p_next, done, timeout in rows:
            learner.add(np.asarray(model.z(x, p)).ravel(), l, np.asarray(model.z(x_next, p_next)).ravel(),
                        terminated=done, episode_end=done or timeout)
    vf = learner.fit()
    # a fresh episode: the vehicle rides the reference at its steady lag; V at its states along the way
    rows, start, goal, d, length = _unicycle_episode(ucfg, model, F, np.random.default_rng(99))
    v = np.array([vf(np.asarray(model.z(x, p)).ravel()) for x, p, *_ in rows])
    dist = np.array([np.linalg.norm(goal - x[:2]) for x, *_ in rows])
    # after the initial transient (first 10 steps): V falls with the distance to the goal
    late = slice(10, None)
    assert v[-1] < v[len(v) // 2] < v[10], (features, v[10], v[len(v) // 2], v[-1])
    rho = np.corrcoef(np.argsort(np.argsort(v[late])), np.argsort(np.argsort(dist[late])))[0, 1]
    assert rho > 0.9, (features, rho)


# ------------------------------------------------------------------------------------------
# Polyak-averaged refits
# ------------------------------------------------------------------------------------------


def _two_refits(polyak: float) -> tuple[QuadraticValueFunction, QuadraticValueFunction, QuadraticValueFunction]:
    """(fit after batch 1, replacement fit after batch 2, the learner's vf after batch 2)."""
    learner = ValueFunctionLearner(1, _vcfg(n_step=3, polyak=polyak), 0.9)
    rng = np.random.default_rng(5)
    for x in rng.uniform(-2, 2, size=30):
        learner.add([x], x**2, [0.5 * x], terminated=False, episode_end=True)
    first = learner.fit()
    for x in rng.uniform(-2, 2, size=30):
        learner.add([x], 3 * x**2 + 1, [0.2 * x], terminated=False, episode_end=True)
    replacement = ValueFunctionLearner(1, _vcfg(n_step=3), 0.9)
    replacement.extend(learner.arrays())
    replacement.vf = first
    replacement.n_fits = 1
    return first, replacement.fit(), learner.fit()


def test_polyak_one_is_replacement_and_half_is_the_average() -> None:
    first, new, vf = _two_refits(1.0)
    np.testing.assert_array_equal(vf.theta, new.theta)
    first, new, vf = _two_refits(0.5)
    assert not np.allclose(first.theta, new.theta)
    np.testing.assert_allclose(vf.theta, 0.5 * first.theta + 0.5 * new.theta, rtol=1e-12)
    # the first fit (from the zero function) is never averaged with zero
    learner = ValueFunctionLearner(1, _vcfg(n_step=3, polyak=0.5), 0.9)
    for x in np.linspace(-2, 2, 20):
        learner.add([x], x**2, [0.5 * x], terminated=True, episode_end=True)
    assert learner.fit().P[0, 0] == pytest.approx(1.0, rel=1e-6)
    with pytest.raises(ValueError, match="polyak"):
        polyak_average(first, new, 0.0)


# ------------------------------------------------------------------------------------------
# Violation penalty in the targets
# ------------------------------------------------------------------------------------------


def test_penalty_ends_the_target_of_a_violating_transition() -> None:
    # two episodes: [l=1, l=2 violating] and [l=5 timed out]; V(z) = 10 everywhere; n = 3
    gamma = 0.9
    l = np.array([1.0, 2.0, 5.0])
    z_next = np.zeros((3, 1))
    terminated = np.array([False, True, False])
    episode_end = np.array([False, True, True])
    tv = np.array([0.0, 40.0, 0.0])  # the horizon env's constraint cost of the violation

    def V(z):
        return np.full(len(z), 10.0)

    none = n_step_targets(l, z_next, terminated, episode_end, gamma, 3, V)
    pen = n_step_targets(l, z_next, terminated, episode_end, gamma, 3, V, terminal_value=tv)
    np.testing.assert_allclose(none, [1 + gamma * 2, 2, 5 + gamma * 10])
    np.testing.assert_allclose(pen, [1 + gamma * 2 + gamma**2 * 40, 2 + gamma * 40, 5 + gamma * 10])
    # the learner passes the penalty only with violation: penalty
    for violation, expected in (("none", 2.0), ("penalty", 2.0 + gamma * 40)):
        learner = ValueFunctionLearner(1, _vcfg(violation=violation, iterations=1), gamma)
        for _ in range(20):
            learner.add([1.0], 2.0, [0.0], terminated=True, episode_end=True, terminal_value=40.0)
        assert learner.fit()(np.array([1.0])) == pytest.approx(expected, rel=1e-6)


def test_frame_arrays_recomputes_the_env_constraint_cost(cfg) -> None:
    df = pd.DataFrame({"z0": [0.0, 0.0], "z_next0": [0.0, 0.0], "l": [1.0, 1.0], "terminated": [False, True],
                       "episode_end": [False, True], "t": [3, 4], "violation": [False, True]})
    cost = cfg.horizon_policy.cart_pendulum
    tv = frame_arrays(df, cfg, "cart_pendulum")["terminal_value"]
    np.testing.assert_allclose(tv, [0.0, cost.lambda_C * (cfg.cart_pendulum.max_steps - 5)])


# ------------------------------------------------------------------------------------------
# Offline fit = one fit on the stored data
# ------------------------------------------------------------------------------------------


def test_offline_collection_is_one_fit_on_its_stored_transitions(cfg) -> None:
    vf_cfg = dataclasses.replace(cfg.value_function, fit_mode="offline", violation="penalty", refit_every=20,
                                 min_samples=20)
    ocfg = with_solver_options(dataclasses.replace(cfg, value_function=vf_cfg), ["cart_pendulum"], jit=False)
    result = collect_fixed_horizon(ocfg, "cart_pendulum", 3, steps=120, progress=False)
    assert result.summary["fits"] == 1  # no refit in the loop, one at the end
    assert result.transitions["violation"].any()  # the penalty path is exercised
    again = fit_stored(ocfg, "cart_pendulum", result.transitions)
    np.testing.assert_array_equal(again.theta, result.value_function.theta)
    # joint mode, same schedule: refits in the loop, and the env hands the learner the
    # constraint cost it charged (the stored table's recomputation agrees)
    joint = dataclasses.replace(ocfg, value_function=dataclasses.replace(vf_cfg, fit_mode="joint"))
    env = make_horizon_env(joint, "cart_pendulum")
    learner = ValueFunctionLearner(env.plant.model.nz, joint.value_function, joint.mpc.gamma)
    rows = []
    for step in closed_loop(env, FixedHorizon(3), seeds=range(100, 140), steps=120, terminal_cost=learner):
        rows.append({"t": step.info["t"], "violation": step.info["violation"], "charged": step.info["cost_constraint"]})
    assert learner.n_fits > 1
    df = pd.DataFrame(rows)
    assert df.violation.any()
    np.testing.assert_array_equal(learner.arrays()["terminal_value"], df.charged.to_numpy())
    np.testing.assert_allclose(frame_arrays(df.assign(**{"z0": 0.0, "z_next0": 0.0, "l": 0.0, "terminated": False,
                                                         "episode_end": False}), joint, "cart_pendulum")["terminal_value"],
                               df.charged.to_numpy(), rtol=1e-12)


# ------------------------------------------------------------------------------------------
# Anchoring the unicycle's value function at the reference point (collision_avoidance.vf_anchor)
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("features", "anchor", "expected"), [
    ("reference", "reference", (0, 1)), ("reference_time", "reference", (0, 1)), ("heading", "reference", (0, 1)),
    ("goal", "reference", ()), ("reference", "none", ()),
])
def test_the_anchor_is_the_position_relative_to_the_reference(cfg, features, anchor, expected) -> None:
    ca_cfg = dataclasses.replace(cfg.collision_avoidance, vf_features=features, vf_anchor=anchor)
    model = collision_avoidance.model(ca_cfg)
    assert model.vf_anchor == expected
    # z[0:2] is pos - tau for every feature set with a reference point: zero at the reference point
    if expected:
        x, p = np.array([2.0, -1.0, 0.3]), np.zeros(model.np_stage)
        p[0:4] = [2.0, -1.0, 5.0, 4.0]  # tau = the vehicle's position, goal elsewhere
        np.testing.assert_allclose(np.asarray(model.z(x, p)).ravel()[0:2], 0.0, atol=1e-12)


def test_the_collection_and_the_stored_fit_use_the_anchor(cfg) -> None:
    from ahmpc.stages.ablations import variant_config

    acfg = with_solver_options(variant_config(cfg, "vf_anchor", "reference"), ["collision_avoidance"], jit=False)
    assert acfg.collision_avoidance.vf_anchor == "reference"
    vf_cfg = dataclasses.replace(acfg.value_function, refit_every=40, min_samples=40)
    acfg = dataclasses.replace(acfg, value_function=vf_cfg)
    result = collect_fixed_horizon(acfg, "collision_avoidance", 5, steps=120, progress=False)
    assert result.summary["fits"] >= 2
    assert result.value_function.q[0] == 0.0 and result.value_function.q[1] == 0.0
    assert np.any(result.value_function.q[2:] != 0.0)  # the other features keep their linear terms
    again = fit_stored(acfg, "collision_avoidance", result.transitions)
    assert again.q[0] == 0.0 and again.q[1] == 0.0


# ------------------------------------------------------------------------------------------
# Parameters: validation names the key
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("section", "key", "value"), [
    ("value_function", "polyak", 0.0), ("value_function", "polyak", 1.5), ("value_function", "structure", "banded"),
    ("value_function", "fit_mode", "online"), ("value_function", "violation", "clip"),
    ("value_function", "lower_bound", "positive"), ("ablations", "lower_bound", ["zero", "zero"]),
    ("collision_avoidance", "vf_features", "angle"), ("collision_avoidance", "vf_anchor", "goal"),
    ("ablations", "vf_anchor", ["none", "none"]), ("ablations", "polyak", [1.0, 1.0]), ("ablations", "starts", [0, 3]),
    ("ablations", "episode_set", "train"),
])
def test_bad_design_parameters_name_their_key(section: str, key: str, value) -> None:
    data = to_dict(load_config())
    data[section][key] = value
    with pytest.raises(ConfigError, match=rf"'{section}\.{key}"):
        config_from_dict(data)


def test_design_choices_table_names_the_lowest_variant_per_option(cfg) -> None:
    from ahmpc.analysis import markdown

    cfg = dataclasses.replace(cfg, value_function=dataclasses.replace(cfg.value_function, structure="full",
                                                                      violation="none"))

    rows = []
    for ablation, totals in (("structure", {"full": [10.0, 30.0], "diagonal": [5.0, 7.0]}),
                             ("violation", {"none": [1.0, 2.0], "penalty": [4.0, 9.0]})):
        for variant, (t5, t10) in totals.items():
            for N, total in ((5, t5), (10, t10)):
                rows.append({"ablation": ablation, "variant": variant, "N_fixed": N, "episode": 0, "total": total,
                             "violation": False, "goal_reached": True, "mean_solve_time_ms": 1.0})
    text = "\n".join(markdown.design_choices(cfg, pd.DataFrame(rows)))
    # the paired rule: diagonal is cheaper on both (horizon, episode) pairs, penalty dearer on both
    assert "Decision by the rule: `diagonal` (gain 14" in text and "**`params.yaml` uses `full`**" in text
    assert "Decision by the rule: keep `none` (no variant cheaper at 95%)" in text
    assert "(`value_function.structure`; this study uses `full`; lowest mean total over the horizons: `diagonal`)" in text
    assert "(`value_function.violation`; this study uses `none`; lowest mean total over the horizons: `none`)" in text
    assert f"the `{cfg.ablations.episode_set}` episodes" in text


def test_ablations_learn_every_value_function_configuration_once_per_replicate(cfg) -> None:
    from ahmpc.collect import replicate_config
    from ahmpc.stages import ablations as stage

    cfg = dataclasses.replace(cfg, ablations=dataclasses.replace(cfg.ablations, replicates=3))
    jobs, rows = stage.plan(cfg, episodes=[])
    vf = {stage.variant_key(cfg, a, v) for a, v in stage.variants(cfg) if stage.uses_value_function(a)}
    novf = {stage.variant_key(cfg, a, v) for a, v in stage.variants(cfg) if not stage.uses_value_function(a)}
    H = len(cfg.ablations.horizons)
    assert "default" in vf and all(k.endswith("-novf") for k in novf)
    assert len(jobs) == 3 * len(vf) * H + len(novf) * H  # solver, starts: one deterministic run, replicate -1
    # the MPC options' defaults are one configuration without value function, scored once
    assert stage.variant_key(cfg, "solver", cfg.mpc.collision_avoidance.solver) == "default-novf"
    assert stage.variant_key(cfg, "starts", cfg.mpc.collision_avoidance.starts) == "default-novf"
    assert {a for a, _ in stage.variants(cfg) if not stage.uses_value_function(a)} == {"solver", "starts"}
    assert {r for (_, _, r) in jobs} == {-1, 0, 1, 2} and all(r == -1 for (k, _, r) in jobs if k in novf)
    # every option's row set: each variant at each horizon and replicate, pointing at its job
    assert len(rows) == sum(len(stage.replicates_of(cfg, a)) * H for a, _ in stage.variants(cfg))
    assert all(job in jobs for _, _, job in rows)
    # replicate r of any variant is collected from replicate r's seed (replicate 0: collect.seed)
    for (key, N, r), (jcfg, ablation, variant, *_rest) in jobs.items():
        if r >= 0:
            seed = replicate_config(stage.variant_config(jcfg, ablation, variant), r).collect.seed
            assert seed == replicate_config(cfg, r).collect.seed
    assert len({replicate_config(cfg, r).collect.seed for r in range(3)}) == 3
    assert replicate_config(cfg, 0).collect.seed == cfg.collect.seed


def test_an_ablation_job_collects_from_its_replicates_seed_and_scores_that_value_function(cfg, tmp_path,
                                                                                          monkeypatch) -> None:
    """The job itself, with the collection and the scoring replaced by recorders: replicate r's
    value function is learned from replicate r's seed with the variant's option, saved under
    ``<key>/r<r>/N<N>``, and the episodes are scored with exactly that file, labelled r."""
    from ahmpc.collect import CollectionResult, replicate_config
    from ahmpc.stages import ablations as stage

    seen = {}

    def collect(vcfg, system, N, steps=None, progress=True):
        seen["collect"] = (vcfg.collect.seed, vcfg.value_function.structure, system, N, steps)
        vf = QuadraticValueFunction(np.eye(2), np.zeros(2), float(vcfg.collect.seed))
        return CollectionResult(system, N, pd.DataFrame(), vf, {})

    def evaluate(vcfg, system, policy, vf_path, use_vf, episodes, labels, record_dir, progress=None):
        seen["evaluate"] = (vf_path, use_vf, dict(labels), vcfg.value_function.structure)
        return None, pd.DataFrame([{**labels, "total": 1.0, "mean_solve_time_ms": 1.0}])

    monkeypatch.setattr(stage, "collect_fixed_horizon", collect)
    monkeypatch.setattr(stage, "evaluate_job", evaluate)
    other = "full" if cfg.value_function.structure == "diagonal" else "diagonal"
    key = stage.variant_key(cfg, "structure", other)
    eps = stage._ablate(tmp_path, cfg, "structure", other, key, 5, 2, episodes=[])
    assert seen["collect"] == (replicate_config(cfg, 2).collect.seed, other, stage.SYSTEM, 5, cfg.ablations.steps)
    vf_path = tmp_path / key / "r2" / "N5" / "value_function.json"
    assert seen["evaluate"][:2] == (str(vf_path), True) and seen["evaluate"][3] == other
    assert QuadraticValueFunction.load(vf_path).c == float(replicate_config(cfg, 2).collect.seed)
    assert seen["evaluate"][2]["replicate"] == 2 and list(eps.replicate) == [2]
    # the solver is scored without a value function: nothing collected, no file
    seen.clear()
    stage._ablate(tmp_path, cfg, "solver", "ipopt", "solver=ipopt-novf", 5, -1, episodes=[])
    assert "collect" not in seen and seen["evaluate"][:2] == (None, False)
    # so is the number of starts, which reaches the MPC's options and nothing else
    seen.clear()
    stage._ablate(tmp_path, cfg, "starts", "1", "starts=1-novf", 5, -1, episodes=[])
    assert "collect" not in seen and seen["evaluate"][:2] == (None, False)
    one = stage.variant_config(cfg, "starts", "1")
    assert one.mpc.collision_avoidance.starts == 1
    assert to_dict(with_solver_options(one, ["collision_avoidance"], starts=cfg.mpc.collision_avoidance.starts)) \
        == to_dict(cfg)
