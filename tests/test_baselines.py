"""Related-work horizon policies (ahmpc.agents.baselines): known answers and a closed-loop smoke test."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import cvxpy as cp
import numpy as np
import pandas as pd
import pytest
import scipy.linalg as sla

from ahmpc.agents.baselines import (PREDICTOR_KIND, PREDICTOR_VERSION, HorizonChoice, IterativeDeepening,
                                    SupervisedHorizon, decrease_margin,
                                    fit_supervised_predictor, iterative_deepening, label_best_horizons,
                                    load_predictors, save_predictors)
from ahmpc.artifacts import ArtifactError, read_tensors, write_tensors
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.mpc import MPC, make_mpc
from ahmpc.systems.base import SystemModel
from ahmpc.value_function import QuadraticValueFunction

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")  # gymnasium's advisory warnings


# ----------------------------------------------------------- iterative deepening on an unstable LTI
A_C, B_C, DT, U_MAX, Q, R = 1.0, 1.0, 0.1, 1.0, 1.0, 0.1  # xdot = x + u (1/s), |u| <= 1, l = x^2 + 0.1 u^2
HORIZON_MAX = 30
ALPHA = 0.9


def _lti_model() -> SystemModel:
    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    empty = ca.Function("none", [x, p], [ca.SX(0, 1)])
    return SystemModel(
        name="lti", f=ca.Function("f", [x, u], [A_C * x + B_C * u]), dt=DT,
        x_lb=np.array([-np.inf]), x_ub=np.array([np.inf]), u_lb=np.array([-U_MAX]), u_ub=np.array([U_MAX]),
        np_stage=1, stage_cost=ca.Function("l", [x, u, p], [Q * x**2 + R * u**2]), hard=empty, soft=empty,
        slack_weight=0.0, z=ca.Function("z", [x, p], [x]))


@pytest.fixture(scope="module")
def lti(cfg):
    """The project MPC on the LTI, its exact one-step discretisation (the MPC's RK4 step) and the
    discounted LQR: terminal cost ``P x^2`` and gain ``K``."""
    model = _lti_model()
    mpc = MPC(model, cfg.mpc.cart_pendulum, cfg.mpc.gamma, HORIZON_MAX)
    F = model.discrete(1)
    A, B = float(F(1.0, 0.0)), float(F(0.0, 1.0))  # F is linear: its images of the unit vectors
    g = cfg.mpc.gamma
    P = float(sla.solve_discrete_are(np.array([[np.sqrt(g) * A]]), np.array([[np.sqrt(g) * B]]),
                                     np.array([[Q]]), np.array([[R]]))[0, 0])
    K = -g * B * P * A / (R + g * B * P * B)
    vf = QuadraticValueFunction(P=np.array([[P]]), q=np.zeros(1), c=0.0)
    return {"mpc": mpc, "A": A, "B": B, "P": P, "K": K, "gamma": g, "vf": vf}


def _cvxpy_solution(lti, N: int, x0: float) -> tuple[np.ndarray, np.ndarray]:
    """The same OCP solved independently as a QP."""
    A, B, P, g = lti["A"], lti["B"], lti["P"], lti["gamma"]
    x, u = cp.Variable(N + 1), cp.Variable(N)
    cost = sum(g**k * (Q * cp.square(x[k]) + R * cp.square(u[k])) for k in range(N)) + g**N * P * cp.square(x[N])
    cons = [x[0] == x0, cp.abs(u) <= U_MAX] + [x[k + 1] == A * x[k] + B * u[k] for k in range(N)]
    cp.Problem(cp.Minimize(cost), cons).solve()
    return x.value, u.value


def _margin_last_step(lti, x: np.ndarray, u: np.ndarray, N: int) -> float:
    P, g = lti["P"], lti["gamma"]
    return P * x[N - 1] ** 2 - g * P * x[N] ** 2 - ALPHA * (Q * x[N - 1] ** 2 + R * u[N - 1] ** 2)


def _margin_lqr_tail(lti, x: np.ndarray) -> float:
    P, g, K = lti["P"], lti["gamma"], lti["K"]
    xN = x[-1]
    uN = float(np.clip(K * xN, -U_MAX, U_MAX))
    return P * xN**2 - g * P * (lti["A"] * xN + lti["B"] * uN) ** 2 - ALPHA * (Q * xN**2 + R * uN**2)


def _known_horizon(lti, x0: float, margin) -> int:
    """Smallest N whose QP solution passes the test, checked to be clear of the solver tolerances."""
    previous = None
    for N in range(1, HORIZON_MAX + 1):
        x, u = _cvxpy_solution(lti, N, x0)
        m = margin(x, u, N)
        if m >= 0:
            assert m > 1e-4 and (previous is None or previous < -1e-4), "test case too close to the threshold"
            return N
        previous = m
    raise AssertionError("no horizon passes")


@pytest.mark.parametrize("x0", [0.5, 0.7, 0.9])
def test_iterative_deepening_stops_at_the_known_horizon(lti, x0):
    """Unstable scalar LTI (pole at +1/s, |u| <= 1: controllable from |x| < 1) with its LQR terminal cost:
    the decrease along the last predicted step holds once that step's input is unsaturated. The
    stopping horizon is computed independently (cvxpy QP + the decrease formula) and grows with |x0|."""
    expected = _known_horizon(lti, x0, lambda x, u, N: _margin_last_step(lti, x, u, N))
    choice, record, warm = iterative_deepening(lti["mpc"], np.array([x0]), np.zeros(1), lambda N: np.zeros((N + 1, 1)),
                                               lti["vf"].theta, None, range(1, HORIZON_MAX + 1), ALPHA)
    assert choice.passed and choice.N == expected == record.N == warm.N
    assert choice.tried == tuple(range(1, expected + 1))
    assert choice.horizon_sum == expected * (expected + 1) // 2
    assert choice.computation_cost(1e-3) == pytest.approx(1e-3 * choice.horizon_sum)
    assert choice.solve_time_s > 0
    x_ref, _ = _cvxpy_solution(lti, expected, x0)
    np.testing.assert_allclose(record.x_pred.ravel(), x_ref, atol=1e-5)


def test_known_horizons_grow_with_the_distance_to_the_origin(lti):
    horizons = [_known_horizon(lti, x0, lambda x, u, N: _margin_last_step(lti, x, u, N)) for x0 in (0.5, 0.7, 0.9)]
    assert horizons[0] < horizons[1] < horizons[2]


def test_krener_terminal_feedback_test_stops_at_the_known_horizon(lti):
    """Krener's form: the saturated LQR feedback run one step from x_N must decrease V."""
    x0 = 0.8
    expected = _known_horizon(lti, x0, lambda x, u, N: _margin_lqr_tail(lti, x))
    K = lti["K"]
    choice, _, _ = iterative_deepening(lti["mpc"], np.array([x0]), np.zeros(1), lambda N: np.zeros((N + 1, 1)),
                                       lti["vf"].theta, None, range(1, HORIZON_MAX + 1), ALPHA,
                                       terminal_feedback=lambda x, p: K * x, extra_steps=1)
    assert choice.passed and choice.N == expected


def test_grid_is_followed_and_the_largest_is_kept_when_none_passes(lti):
    """From x0 = 0.9 the known horizon is beyond 10: a grid up to 10 tries everything and keeps 10."""
    grid = (2, 4, 6, 8, 10)
    choice, record, _ = iterative_deepening(lti["mpc"], np.array([0.9]), np.zeros(1), lambda N: np.zeros((N + 1, 1)),
                                            lti["vf"].theta, None, grid, ALPHA)
    assert not choice.passed and choice.N == 10 and choice.tried == grid and record.N == 10
    m = decrease_margin(lti["mpc"], record, np.zeros((11, 1)), lti["vf"].theta, ALPHA)
    assert m < 0


@pytest.mark.parametrize("kwargs, match", [
    ({"horizons": (5, 3)}, "increasing"), ({"horizons": (0, 3)}, r"\[1, 30\]"), ({"horizons": ()}, "non-empty"),
    ({"alpha": 0.0}, "alpha"), ({"theta": np.zeros(3)}, "needs one"),
])
def test_iterative_deepening_bad_input(lti, kwargs, match):
    args = {"horizons": (1, 2), "alpha": ALPHA, "theta": lti["vf"].theta, **kwargs}
    with pytest.raises(ValueError, match=match):
        iterative_deepening(lti["mpc"], np.array([0.5]), np.zeros(1), lambda N: np.zeros((N + 1, 1)), args["theta"],
                            None, args["horizons"], args["alpha"])


# ---------------------------------------------------------------- cart-pendulum closed loop (VM)
def _cart_pendulum_lqr_value_function(mpc: MPC) -> QuadraticValueFunction:
    """Discounted LQR of the linearisation at the upright equilibrium, as ``V(z)``, ``z = [x, eta_r]``:
    ``(x - eta_r e1)' P (x - eta_r e1)`` (the dynamics do not depend on the cart position)."""
    model, g = mpc.model, mpc.gamma
    x, u, p = ca.SX.sym("x", 4), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    F = model.discrete(1)(x, u)
    l = model.stage_cost(x, u, p)
    at = {"x": np.zeros(4), "u": np.zeros(1), "p": np.zeros(1)}
    jac = ca.Function("lin", [x, u, p], [ca.jacobian(F, x), ca.jacobian(F, u), ca.hessian(l, x)[0], ca.hessian(l, u)[0]])
    A, B, Hx, Hu = (np.array(v) for v in jac(at["x"], at["u"], at["p"]))
    P = sla.solve_discrete_are(np.sqrt(g) * A, np.sqrt(g) * B, Hx / 2, Hu / 2)
    e = np.array([1.0, 0, 0, 0])
    Pz = np.block([[P, -(P @ e)[:, None]], [-(P @ e)[None, :], np.array([[e @ P @ e]])]])
    return QuadraticValueFunction(P=Pz, q=np.zeros(5), c=0.0)


@pytest.fixture(scope="module")
def cp_env(cfg):
    mpc = make_mpc(cfg, "cart_pendulum")
    return make_horizon_env(cfg, "cart_pendulum", mpc=mpc, terminal_cost=_cart_pendulum_lqr_value_function(mpc))


def test_iterative_deepening_runs_in_the_cart_pendulum_loop(cp_env):
    grid = (5, 10, 20, 30)
    policy = IterativeDeepening(cp_env, grid, alpha=0.5)
    obs, _ = cp_env.reset(seed=3)
    for _ in range(4):
        N = policy.horizon(obs)
        choice = policy.last_choice
        assert isinstance(choice, HorizonChoice) and N == choice.N
        assert choice.tried == grid[: len(choice.tried)] and choice.tried[-1] == N
        record, warm = policy.last_solve
        assert record.N == N
        # the premise of handing the solve over: solving N again repeats the policy's last solve exactly
        plant = cp_env.plant
        again, again_warm = cp_env.mpc.solve(N, plant.x, cp_env.u_prev, plant.mpc_parameters(N), cp_env.theta,
                                             cp_env.warm)
        np.testing.assert_array_equal(again.x_pred, record.x_pred)
        np.testing.assert_array_equal(again_warm.lam_g, warm.lam_g)
        with pytest.raises(ValueError, match="handed a solve of horizon"):
            cp_env.step_horizon(N + 1, policy.last_solve)
        obs, _, terminated, truncated, info = cp_env.step_horizon(N, policy.last_solve)
        assert cp_env.last_record is record and cp_env.warm is warm  # taken, not solved again
        assert info["cost_computation"] == pytest.approx(cp_env.cost.lambda_N * N)
        assert choice.computation_cost(cp_env.cost.lambda_N) >= info["cost_computation"]
        if terminated or truncated:
            break


def test_labels_are_the_smallest_horizon_within_tolerance(cp_env):
    grid, tol = (5, 10, 20), 0.01
    episodes = [{"x0": [0.1, 0.0, 0.05, 0.0], "references": [0.5, -0.3, 0.2]},
                {"x0": [0.0, 0.0, 0.0, 0.0], "references": [0.0, 0.0, 0.0]}]  # the second rests upright at its reference
    frame = label_best_horizons(cp_env, episodes, grid, tol, max_steps=3)
    assert len(frame) == 6 and set(frame.episode) == {0, 1}
    du = frame[[f"du_N{N}" for N in grid]].to_numpy()
    assert np.all(du[:, -1] == 0.0)  # the reference against itself
    expected = [min(N for N, d in zip(grid, row) if d <= tol) for row in du]
    assert frame.N_best.tolist() == expected
    # at the equilibrium every horizon applies u = 0: the label is the shortest horizon
    assert (frame[frame.episode == 1].N_best == grid[0]).all()
    obs_cols = [c for c in frame.columns if c.startswith("obs_")]
    assert len(obs_cols) == cp_env.observation_space.shape[0]


# ---------------------------------------------------------------------------- supervised predictor
GRID = tuple(range(5, 55, 5))


def _rule(obs: np.ndarray) -> np.ndarray:
    """A known best-N rule: linear in two of four features, snapped to the grid."""
    raw = 27.5 + 20.0 * obs[:, 0] - 10.0 * obs[:, 1]
    grid = np.asarray(GRID)
    return grid[np.argmin(np.abs(raw[:, None] - grid[None, :]), axis=1)]


def _synthetic(n: int, seed: int) -> pd.DataFrame:
    obs = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n, 4))
    frame = pd.DataFrame(obs, columns=[f"obs_{j}" for j in range(4)])
    frame["N_best"] = _rule(obs)
    return frame


@pytest.fixture(scope="module")
def predictor():
    return fit_supervised_predictor(_synthetic(1500, 0), seed=0, max_iter=600, horizons=GRID)


def test_predictor_recovers_a_known_rule(predictor):
    test = _synthetic(1000, 1)
    X = test[[f"obs_{j}" for j in range(4)]].to_numpy()
    pred = predictor.predict(X)
    assert set(pred) <= set(GRID)
    exact = np.mean(pred == test.N_best.to_numpy())
    within_one_step = np.mean(np.abs(pred - test.N_best.to_numpy()) <= 5)
    assert exact >= 0.9 and within_one_step >= 0.99
    policy = SupervisedHorizon(predictor)
    assert policy.horizon(X[0].astype(np.float32)) == pred[0]


def test_predictor_is_seeded_and_survives_save_load(predictor, tmp_path):
    """Same seed, same fit; the replicates' predictors come back from one file in order, to the bit."""
    X = _synthetic(50, 2)[[f"obs_{j}" for j in range(4)]].to_numpy()
    again = fit_supervised_predictor(_synthetic(1500, 0), seed=0, max_iter=600, horizons=GRID)
    np.testing.assert_array_equal(again.pipeline.predict(X), predictor.pipeline.predict(X))
    other = fit_supervised_predictor(_synthetic(300, 3), seed=1, hidden=(8,), max_iter=200, horizons=GRID)
    assert not np.array_equal(other.pipeline.predict(X), predictor.pipeline.predict(X))
    path = tmp_path / "model" / "predictor.safetensors"
    save_predictors(path, [predictor, other])
    loaded = load_predictors(path)
    assert len(loaded) == 2
    for back, fitted in zip(loaded, (predictor, other)):
        assert back.features == fitted.features and back.horizons == GRID
        np.testing.assert_array_equal(back.pipeline.predict(X), fitted.pipeline.predict(X))  # raw, to the bit
        np.testing.assert_array_equal(back.predict(X), fitted.predict(X))
    assert save_predictors(tmp_path / "again.safetensors", [again, other]).read_bytes() == path.read_bytes()
    assert save_predictors(tmp_path / "reloaded.safetensors", loaded).read_bytes() == path.read_bytes()
    with pytest.raises(ValueError, match="no predictor"):
        save_predictors(tmp_path / "empty.safetensors", [])


def test_predictor_regresses_as_its_pipeline_to_the_bit(predictor, tmp_path):
    """The closed loop's prediction (no scikit-learn validation per call) is the pipeline's
    ``predict``, bit for bit: for single rows as the loop asks, for batches, for a model of
    another shape, and after a save and load."""
    X = np.random.default_rng(4).normal(scale=2.0, size=(200, 4))
    other = fit_supervised_predictor(_synthetic(300, 3), seed=1, hidden=(8,), max_iter=200, horizons=GRID)
    save_predictors(tmp_path / "p.safetensors", [predictor, other])
    for model in (predictor, other, *load_predictors(tmp_path / "p.safetensors")):
        expected = model.pipeline.predict(X)
        assert np.array_equal(model.regress(X), expected)
        # one row at a time against the pipeline on that row (BLAS may round a 1-row product
        # otherwise than the same row inside a batch)
        assert all(np.array_equal(model.regress(X[i:i + 1]), model.pipeline.predict(X[i:i + 1])) for i in range(len(X)))
    row = X[:1].copy()
    predictor.regress(row)
    assert np.array_equal(row, X[:1])  # the caller's array is not scaled in place


def _same(a, b) -> bool:
    """Equality of episode specs (nested dicts and lists of arrays and numbers)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return bool(np.array_equal(a, b))


def test_each_replicate_has_its_own_labelling_episodes_and_fitting_seed(cfg):
    """Replicate r's labelling episodes and regressor seed are its own, and the same on every call."""
    from ahmpc.stages.train_supervised_predictor import fit_seed, labelling_episodes

    for system in ("cart_pendulum", "collision_avoidance"):
        first = [labelling_episodes(cfg, system, r) for r in range(3)]
        assert len(first[0]) == cfg.baselines.supervised.episodes
        assert all(_same(labelling_episodes(cfg, system, r), first[r]) for r in range(3))
        assert not _same(first[0], first[1]) and not _same(first[1], first[2])
        assert len({fit_seed(cfg, system, r) for r in range(3)}) == 3
        assert fit_seed(cfg, system, 1) == fit_seed(cfg, system, 1)


def test_supervised_baseline_runs_the_predictor_of_its_replicate(predictor, cfg, tmp_path):
    """``evaluate_baselines`` builds replicate r's policy from predictor r of the saved file."""
    from ahmpc.rollout.records import SUPERVISED
    from ahmpc.stages.evaluate_baselines import _policy

    X = _synthetic(200, 4)[[f"obs_{j}" for j in range(4)]].to_numpy()
    other = fit_supervised_predictor(_synthetic(300, 5).assign(N_best=GRID[0]), seed=1, max_iter=50, horizons=GRID)
    save_predictors(tmp_path / "supervised.safetensors", [predictor, other])
    for r, fitted in enumerate((predictor, other)):
        policy = _policy(cfg, SUPERVISED, r, tmp_path)
        np.testing.assert_array_equal([policy.horizon(x) for x in X], fitted.predict(X))
    assert not np.array_equal(predictor.predict(X), other.predict(X))


def test_foreign_or_pickled_predictor_is_refused_without_running_it(predictor, tmp_path):
    """The joblib (pickle) file of the same model, garbage and a SAC file are refused in one line
    naming the file, and the pickle's planted code does not run."""
    import joblib

    marker = tmp_path / "ran.txt"

    class Planted:
        def __reduce__(self):
            return (Path.write_text, (marker, "code from the archive ran"))

    pickled = tmp_path / "supervised.safetensors"
    joblib.dump({"pipeline": predictor.pipeline, "planted": Planted()}, pickled)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\xff" * 64)
    other = tmp_path / "vf.safetensors"
    write_tensors(other, {"a": np.zeros(3)}, {"kind": "SAC policy", "version": 1})
    for bad, why in ((pickled, "not safetensors"), (garbage, "not safetensors"), (other, "a 'SAC policy' file")):
        with pytest.raises(ArtifactError) as err:
            load_predictors(bad)
        assert str(err.value).startswith(f"{bad}: ") and why in str(err.value) and "\n" not in str(err.value)
    assert not marker.exists()
    wrong = tmp_path / "wrong_shapes.safetensors"
    save_predictors(wrong, [predictor])
    tensors, header = read_tensors(wrong, PREDICTOR_KIND, PREDICTOR_VERSION)
    write_tensors(wrong, {**tensors, "r0/layer0/weight": tensors["r0/layer0/weight"][:-1]}, header)
    with pytest.raises(ArtifactError, match=f"{wrong}: inconsistent supervised predictor"):
        load_predictors(wrong)
    write_tensors(wrong, {}, {**header, "replicates": []})
    with pytest.raises(ArtifactError, match=f"{wrong}: inconsistent supervised predictor.*no replicate"):
        load_predictors(wrong)


def test_predictor_bad_input():
    with pytest.raises(ValueError, match="N_best"):
        fit_supervised_predictor(pd.DataFrame({"obs_0": [1.0, 2.0]}), seed=0)
    with pytest.raises(ValueError, match="feature"):
        fit_supervised_predictor(pd.DataFrame({"N_best": [5, 10]}), seed=0)
    with pytest.raises(ArtifactError, match="nowhere.safetensors: no such supervised horizon predictor file"):
        load_predictors("nowhere.safetensors")
