"""Tests for ahmpc.value_function: targets, PSD fit, (de)serialisation, fitted value iteration."""

from __future__ import annotations

import json

import cvxpy as cp
import numpy as np
import pytest

from ahmpc.config import ValueFunctionConfig
from ahmpc.value_function import (
    QuadraticValueFunction,
    ValueFunctionLearner,
    fit_quadratic,
    n_params,
    n_step_targets,
    polyak_average,
)


def _random_psd(rng: np.random.Generator, nz: int) -> np.ndarray:
    B = rng.normal(size=(nz, nz))
    return B @ B.T + 0.1 * np.eye(nz)


def _sse(P: np.ndarray, q: np.ndarray, c: float, z: np.ndarray, y: np.ndarray) -> float:
    pred = np.einsum("ni,ij,nj->n", z, P, z) + z @ q + c
    return float(np.sum((pred - y) ** 2))


def _targets_reference(l, z_next, terminated, episode_end, gamma, n, V) -> np.ndarray:
    """Plain-loop transcription of the target definition (for cross-checking the vectorised one)."""
    T = len(l)
    ends = np.asarray(episode_end, bool) | np.asarray(terminated, bool)
    ends[-1] = True
    y = np.zeros(T)
    for t in range(T):
        total, k = 0.0, 0
        while True:
            total += gamma**k * l[t + k]
            if k + 1 == n or ends[t + k]:
                break
            k += 1
        last = t + k
        if not terminated[last]:
            total += gamma ** (k + 1) * float(V(z_next[last][None, :])[0])
        y[t] = total
    return y


# ---------------------------------------------------------------------------------------------
# 1. n-step targets
# ---------------------------------------------------------------------------------------------

# Three episodes, concatenated (11 transitions, z scalar, V(z) = z):
#   A: t = 0..3, terminated at t = 3 (no bootstrap).
#   B: t = 4..5, time-out at t = 5 (episode_end, not terminated: bootstrap).
#   C: t = 6..10, the data end mid-episode (t = 10 carries no flag: treated as an end, bootstrap).
L = np.array([1.0, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11])
Z_NEXT = 10.0 * np.arange(1, 12)[:, None]  # z_next[t] = 10 (t + 1)
TERMINATED = np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0], dtype=bool)
EPISODE_END = np.array([0, 0, 0, 1, 0, 1, 0, 0, 0, 0, 0], dtype=bool)
V_LINEAR = QuadraticValueFunction(P=np.zeros((1, 1)), q=np.array([1.0]), c=0.0)  # V(z) = z


def test_n_step_targets_hand_computed() -> None:
    g = 0.9
    expected = [
        # A: full window 0..2 bootstraps from z_next[2] = 30.
        1 + g * 2 + g**2 * 3 + g**3 * 30,
        # A: window 1..3 ends exactly at the termination: no bootstrap.
        2 + g * 3 + g**2 * 4,
        # A: window cut short by the termination (n' = 2): no bootstrap.
        3 + g * 4,
        # A: would run into episode B; cut at the termination (n' = 1): no bootstrap.
        4,
        # B: would run into episode C; cut by the time-out at t = 5: bootstrap from z_next[5] = 60.
        5 + g * 6 + g**2 * 60,
        6 + g * 60,
        # C: full windows bootstrap from z_next[t + 2].
        7 + g * 8 + g**2 * 9 + g**3 * 90,
        8 + g * 9 + g**2 * 10 + g**3 * 100,
        9 + g * 10 + g**2 * 11 + g**3 * 110,
        # C: the data end mid-episode: windows shortened, bootstrap from the last z_next = 110.
        10 + g * 11 + g**2 * 110,
        11 + g * 110,
    ]
    y = n_step_targets(L, Z_NEXT, TERMINATED, EPISODE_END, gamma=g, n=3, V=V_LINEAR)
    np.testing.assert_allclose(y, expected, rtol=1e-12)
    # A couple of the numbers spelled out, as a check on the expressions above.
    assert y[0] == pytest.approx(27.1)
    assert y[4] == pytest.approx(59.0)
    assert y[10] == pytest.approx(110.0)


def test_n_step_targets_final_transition_terminated_has_no_bootstrap() -> None:
    terminated = TERMINATED.copy()
    terminated[-1] = True
    y = n_step_targets(L, Z_NEXT, terminated, EPISODE_END, gamma=0.9, n=3, V=V_LINEAR)
    assert y[10] == pytest.approx(11.0)
    assert y[9] == pytest.approx(10 + 0.9 * 11)


def test_n_step_targets_n1_is_one_step_bellman() -> None:
    y = n_step_targets(L, Z_NEXT, TERMINATED, EPISODE_END, gamma=0.9, n=1, V=V_LINEAR)
    expected = L + 0.9 * Z_NEXT[:, 0] * ~TERMINATED
    np.testing.assert_allclose(y, expected, rtol=1e-12)


def test_n_step_targets_match_loop_reference_on_random_data() -> None:
    rng = np.random.default_rng(1)
    T, nz = 300, 3
    vf = QuadraticValueFunction(P=_random_psd(rng, nz), q=rng.normal(size=nz), c=0.7)
    l = rng.normal(size=T)
    z_next = rng.normal(size=(T, nz))
    terminated = rng.random(T) < 0.03
    episode_end = terminated | (rng.random(T) < 0.05)
    for n in (1, 4, 32):
        y = n_step_targets(l, z_next, terminated, episode_end, 0.95, n, vf)
        ref = _targets_reference(l, z_next, terminated, episode_end, 0.95, n, vf)
        np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12)


def test_n_step_targets_satisfy_the_n_step_recursion_at_scale() -> None:
    """On a collection-sized data set (15k transitions, n = 32): ``y_n[t] = l[t] + gamma y_{n-1}[t+1]``
    inside an episode, ``l[t] + gamma V(z_next[t])`` (no bootstrap if terminated) at its end, and
    ``y_1`` is the one-step target; a window that crossed an episode boundary would break it."""
    rng = np.random.default_rng(2)
    T, nz, g = 15_000, 5, 0.99
    vf = QuadraticValueFunction(P=_random_psd(rng, nz), q=rng.normal(size=nz), c=0.3)
    l = rng.normal(size=T)
    z_next = rng.normal(size=(T, nz))
    terminated = rng.random(T) < 0.002
    episode_end = terminated | (rng.random(T) < 0.004)
    ends = episode_end | terminated
    ends[-1] = True
    boot = vf(z_next) * ~terminated
    one_step = l + g * boot
    np.testing.assert_allclose(n_step_targets(l, z_next, terminated, episode_end, g, 1, vf), one_step, rtol=1e-12)
    y_prev = n_step_targets(l, z_next, terminated, episode_end, g, 31, vf)
    y = n_step_targets(l, z_next, terminated, episode_end, g, 32, vf)
    inside = ~ends
    np.testing.assert_allclose(y[:-1][inside[:-1]], (l[:-1] + g * y_prev[1:])[inside[:-1]], rtol=1e-9)
    np.testing.assert_allclose(y[ends], one_step[ends], rtol=1e-12)
    assert ends.sum() > 50 and inside.sum() > 10_000  # both cases are exercised


def test_n_step_targets_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        n_step_targets(L[:-1], Z_NEXT, TERMINATED, EPISODE_END, 0.9, 3, V_LINEAR)
    with pytest.raises(ValueError):
        n_step_targets(L, Z_NEXT, TERMINATED, EPISODE_END, 0.9, 0, V_LINEAR)
    with pytest.raises(ValueError):
        n_step_targets(L, Z_NEXT, TERMINATED, EPISODE_END, 1.5, 3, V_LINEAR)


# ---------------------------------------------------------------------------------------------
# 2./3. PSD least-squares fit
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("scale", "shift", "ridge", "tol"),
    [
        # Default ridge: its (tiny) bias is what limits the accuracy.
        (np.ones(5), np.zeros(5), 1e-6, 1e-4),
        # No ridge, shifted and anisotropic data: normalisation and the exact back-mapping must
        # not lose accuracy.
        (np.array([1.0, 3.0, 0.5, 2.0, 1.0]), np.array([1.0, -2.0, 0.0, 0.5, 3.0]), 0.0, 1e-6),
    ],
)
def test_fit_recovers_convex_quadratic(scale, shift, ridge, tol) -> None:
    rng = np.random.default_rng(3)
    nz = 5
    P, q, c = _random_psd(rng, nz), rng.normal(size=nz), 1.7
    z = rng.normal(size=(2000, nz)) * scale + shift
    y = QuadraticValueFunction(P=P, q=q, c=c)(z)
    vf = fit_quadratic(z, y, ridge=ridge)
    assert np.linalg.norm(vf.P - P) / np.linalg.norm(P) < tol
    assert np.linalg.norm(vf.q - q) / np.linalg.norm(q) < tol
    assert abs(vf.c - c) / abs(c) < tol


def test_fit_indefinite_data_gives_best_psd_fit() -> None:
    rng = np.random.default_rng(4)
    nz = 5
    Q, _ = np.linalg.qr(rng.normal(size=(nz, nz)))
    P_true = Q @ np.diag([2.0, 1.0, -1.0, 0.5, -0.3]) @ Q.T
    q_true, c_true = rng.normal(size=nz), 0.5
    z = rng.normal(size=(2000, nz))
    y = np.einsum("ni,ij,nj->n", z, P_true, z) + z @ q_true + c_true

    vf = fit_quadratic(z, y, ridge=0.0)
    assert np.linalg.eigvalsh(vf.P)[0] >= -1e-9
    sse = _sse(vf.P, vf.q, vf.c, z, y)

    # Beats simple PSD alternatives: the zero function, and the true P projected onto the PSD cone
    # (with the true q, c).
    w, U = np.linalg.eigh(P_true)
    P_proj = (U * np.maximum(w, 0.0)) @ U.T
    assert sse < _sse(np.zeros((nz, nz)), np.zeros(nz), 0.0, z, y)
    assert sse < _sse(P_proj, q_true, c_true, z, y)
    # The constraint is active: the unconstrained fit (exact here) is strictly better.
    assert sse > 1e-3 * np.sum((y - y.mean()) ** 2)

    # Local optimality: no small feasible perturbation (PSD direction for P, any for q, c) helps.
    for _ in range(20):
        B = rng.normal(size=(nz, nz))
        D = B @ B.T  # P + eps D stays PSD for eps > 0
        dq, dc = rng.normal(size=nz), rng.normal()
        for eps in (1e-3, 1e-2):
            assert _sse(vf.P + eps * D, vf.q + eps * dq, vf.c + eps * dc, z, y) >= sse * (1 - 1e-6)
            assert _sse(vf.P, vf.q - eps * dq, vf.c - eps * dc, z, y) >= sse * (1 - 1e-6)


def test_fit_handles_constant_column() -> None:
    rng = np.random.default_rng(5)
    z = np.column_stack([rng.normal(size=500), np.full(500, 3.0)])  # e.g. a fixed reference p
    y = 2.0 * z[:, 0] ** 2 + z[:, 0] + 4.0
    vf = fit_quadratic(z, y)
    assert np.all(np.isfinite(vf.theta))
    assert np.linalg.eigvalsh(vf.P)[0] >= -1e-9
    np.testing.assert_allclose(vf(z), y, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("structure", ["diagonal", "full"])
def test_anchored_fit_recovers_a_quadratic_without_those_linear_terms(structure) -> None:
    rng = np.random.default_rng(11)
    z = rng.normal(size=(600, 3)) * [1.0, 2.0, 0.5] + [0.3, -1.0, 2.0]  # not centred: the anchor must hold in raw z
    P = np.diag([2.0, 0.5, 1.0]) if structure == "diagonal" else np.array([[2.0, 0.3, 0.0], [0.3, 0.5, 0.1], [0.0, 0.1, 1.0]])
    true = QuadraticValueFunction(P=P, q=np.array([0.0, 0.0, 1.5]), c=3.0)
    vf = fit_quadratic(z, true(z), ridge=0.0, structure=structure, anchor=(0, 1))
    np.testing.assert_allclose(vf.P, P, atol=1e-5)
    np.testing.assert_allclose(vf.q, true.q, atol=1e-5)
    assert vf.q[0] == 0.0 and vf.q[1] == 0.0  # exactly
    assert vf.c == pytest.approx(3.0, abs=1e-5)


def test_anchored_fit_is_the_least_squares_fit_without_those_columns() -> None:
    """Known answer: with the PSD constraint inactive, fixing q[0] = 0 is ordinary least squares
    on the raw features with the column z_0 left out."""
    rng = np.random.default_rng(12)
    z = rng.normal(size=(800, 2)) + [1.5, -0.5]
    y = 2.0 * z[:, 0] ** 2 + 1.0 * z[:, 1] ** 2 + 3.0 * z[:, 0] - 2.0 * z[:, 1] + 1.0 + 0.1 * rng.normal(size=800)
    vf = fit_quadratic(z, y, ridge=0.0, structure="diagonal", anchor=(0,))
    X = np.column_stack([z[:, 0] ** 2, z[:, 1] ** 2, z[:, 1], np.ones(len(y))])
    w = np.linalg.lstsq(X, y, rcond=None)[0]
    np.testing.assert_allclose(np.diag(vf.P), w[:2], rtol=1e-4)
    np.testing.assert_allclose(vf.q, [0.0, w[2]], atol=1e-4)
    assert vf.c == pytest.approx(w[3], rel=1e-4)
    free = fit_quadratic(z, y, ridge=0.0, structure="diagonal")
    assert _sse(vf.P, vf.q, vf.c, z, y) > _sse(free.P, free.q, free.c, z, y)  # the constraint costs fit


def test_anchor_outside_the_features_is_rejected() -> None:
    z = np.random.default_rng(0).normal(size=(50, 2))
    with pytest.raises(ValueError, match=r"anchor indices must lie in 0..1, got \[2\]"):
        fit_quadratic(z, z[:, 0] ** 2, anchor=(2,))


def test_learner_passes_its_anchor_to_every_fit() -> None:
    cfg = ValueFunctionConfig(n_step=1, refit_every=1000, iterations=2, ridge=1e-6, min_samples=10, solver="CLARABEL",
                              structure="diagonal", fit_mode="joint", polyak=0.5, violation="none",
                              lower_bound="none")
    rng = np.random.default_rng(3)
    learner = ValueFunctionLearner(2, cfg, 0.9, anchor=(1,))
    for _ in range(200):
        z = rng.normal(size=2) + [1.0, 2.0]
        learner.add(z, float(z @ z + z[1]), 0.9 * z, False, False)
    for _ in range(3):  # the first fit, then Polyak averages of anchored fits
        assert learner.fit().q[1] == 0.0


def test_fit_falls_back_to_another_solver() -> None:
    rng = np.random.default_rng(6)
    z = rng.normal(size=(200, 2))
    y = z[:, 0] ** 2 - z[:, 1] ** 2  # indefinite: the cvxpy path is used
    with pytest.warns(RuntimeWarning, match="not installed"):
        vf = fit_quadratic(z, y, solver="NO_SUCH_SOLVER")
    assert np.linalg.eigvalsh(vf.P)[0] >= -1e-9


def test_fit_raises_runtime_error_if_all_solvers_fail(monkeypatch: pytest.MonkeyPatch) -> None:
    def failing_solve(self, *args, **kwargs):
        raise cp.error.SolverError("boom")

    monkeypatch.setattr(cp.Problem, "solve", failing_solve)
    rng = np.random.default_rng(7)
    z = rng.normal(size=(200, 2))
    y = z[:, 0] ** 2 - z[:, 1] ** 2
    with pytest.raises(RuntimeError, match="every solver"):
        fit_quadratic(z, y)


# ---------------------------------------------------------------------------------------------
# 4. Parameters, evaluation, serialisation
# ---------------------------------------------------------------------------------------------


def test_theta_round_trip_and_evaluation() -> None:
    rng = np.random.default_rng(8)
    nz = 4
    P, q, c = _random_psd(rng, nz), rng.normal(size=nz), -0.4
    vf = QuadraticValueFunction(P=P, q=q, c=c)
    assert n_params(nz) == 21 and vf.theta.shape == (21,) and vf.theta.dtype == np.float64
    np.testing.assert_array_equal(vf.theta[:16], P.ravel())  # row-major P first
    np.testing.assert_array_equal(vf.theta[16:20], q)
    assert vf.theta[-1] == c
    vf2 = QuadraticValueFunction.from_theta(vf.theta, nz)
    np.testing.assert_array_equal(vf2.theta, vf.theta)

    z = rng.normal(size=(7, nz))
    expected = np.array([zi @ P @ zi + q @ zi + c for zi in z])
    np.testing.assert_allclose(vf(z), expected, rtol=1e-12)
    single = vf(z[0])
    assert isinstance(single, float) and single == pytest.approx(expected[0], rel=1e-12)

    zero = QuadraticValueFunction.zero(nz)
    assert zero.nz == nz and np.all(zero.theta == 0) and np.all(zero(z) == 0)
    with pytest.raises(ValueError):
        QuadraticValueFunction.from_theta(vf.theta[:-1], nz)
    with pytest.raises(ValueError):
        vf(np.zeros(nz + 1))
    with pytest.raises(ValueError):  # not PSD
        QuadraticValueFunction(P=-np.eye(2), q=np.zeros(2), c=0.0)


def test_save_load_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(9)
    vf = QuadraticValueFunction(P=_random_psd(rng, 3), q=rng.normal(size=3), c=2.5)
    json.dumps(vf.to_dict())  # JSON-serialisable
    np.testing.assert_array_equal(QuadraticValueFunction.from_dict(vf.to_dict()).theta, vf.theta)
    path = tmp_path / "sub" / "vf.json"
    vf.save(path)
    np.testing.assert_array_equal(QuadraticValueFunction.load(path).theta, vf.theta)
    with pytest.raises(FileNotFoundError, match="missing.json"):
        QuadraticValueFunction.load(tmp_path / "missing.json")


# ---------------------------------------------------------------------------------------------
# 5. Fitted value iteration
# ---------------------------------------------------------------------------------------------


def _cfg(**kw) -> ValueFunctionConfig:
    base = dict(n_step=3, refit_every=20, iterations=3, ridge=1e-8, min_samples=30, solver="CLARABEL",
                structure="full", fit_mode="joint", polyak=1.0, violation="none", lower_bound="none")
    base.update(kw)
    return ValueFunctionConfig(**base)


def test_learner_refits_on_schedule_and_learns_linear_system_value() -> None:
    # x' = 0.5 x, l = x^2, episodes of 10 steps ending in a time-out (bootstrap). The true
    # infinite-horizon value is V(x) = x^2 / (1 - gamma * 0.25).
    gamma = 0.9
    learner = ValueFunctionLearner(nz=1, cfg=_cfg(), gamma=gamma)
    assert len(learner) == 0 and learner.n_fits == 0 and np.all(learner.vf.theta == 0)
    rng = np.random.default_rng(10)
    refit_at = []
    for _ in range(10):
        x = rng.uniform(-2.0, 2.0)
        for k in range(10):
            x_next = 0.5 * x
            if learner.add(np.array([x]), x**2, np.array([x_next]), terminated=False, episode_end=k == 9):
                refit_at.append(len(learner))
            x = x_next
    # Every 20 transitions, once at least 30 are stored.
    assert refit_at == [40, 60, 80, 100]
    assert learner.n_fits == 4 and len(learner) == 100

    a_true = 1.0 / (1.0 - gamma * 0.25)
    assert learner.vf.P[0, 0] == pytest.approx(a_true, rel=1e-3)
    assert abs(learner.vf.q[0]) < 1e-3 and abs(learner.vf.c) < 1e-3
    xs = np.linspace(-2.0, 2.0, 9)[:, None]
    np.testing.assert_allclose(learner.vf(xs), a_true * xs[:, 0] ** 2, atol=1e-2)

    data = learner.arrays()
    assert data["z"].shape == (100, 1) and data["z_next"].shape == (100, 1)
    assert data["episode_end"].sum() == 10 and not data["terminated"].any()
    assert learner.fit() is learner.vf and learner.n_fits == 5


def test_learner_terminal_episodes_do_not_bootstrap() -> None:
    # Same system, but every episode is one step that terminates: the targets are exactly x^2
    # whatever V is, so the fit must be V(x) = x^2 (bootstrapping would drive it towards
    # x^2 / (1 - 0.9 * 0.25) instead).
    learner = ValueFunctionLearner(nz=1, cfg=_cfg(refit_every=1000, min_samples=1000), gamma=0.9)
    rng = np.random.default_rng(11)
    for x in rng.uniform(-2.0, 2.0, size=50):
        assert not learner.add(np.array([x]), x**2, np.array([0.5 * x]), terminated=True, episode_end=False)
    assert learner.n_fits == 0
    assert learner.arrays()["episode_end"].all()  # terminated implies an episode end
    vf = learner.fit()
    assert vf.P[0, 0] == pytest.approx(1.0, rel=1e-5)
    assert abs(vf.q[0]) < 1e-5 and abs(vf.c) < 1e-5


@pytest.mark.parametrize("options", [dict(structure="diagonal", lower_bound="zero", polyak=0.5),
                                     dict(structure="full", violation="penalty", n_step=5)])
def test_a_refit_is_its_sweeps_from_scratch_bit_for_bit(options) -> None:
    """The learner computes the targets' windows and the fit's design once per refit and the
    buffer's arrays once per transition; every refit must still be the definition: each sweep
    ``n_step_targets`` with the fit so far, then ``fit_quadratic`` on the whole buffer, then the
    Polyak step. Exact equality: the shortcut must compute the same numbers, not close ones."""
    cfg = _cfg(**options)
    learner = ValueFunctionLearner(nz=3, cfg=cfg, gamma=0.95, anchor=(1,))
    rng = np.random.default_rng(12)
    expected = QuadraticValueFunction.zero(3)
    for fit in range(3):
        for i in range(cfg.refit_every):
            z = rng.normal(size=3) * [1.0, 5.0, 0.1]
            learner.add(z, float(z @ z + rng.random()), 0.8 * z, terminated=i == 7, episode_end=i % 9 == 8,
                        terminal_value=float(i), refit=False)
        data = learner.arrays()
        reference = {k: np.array(v) for k, v in (("z", learner._z), ("l", learner._l), ("z_next", learner._z_next),
                                                ("terminated", learner._terminated),
                                                ("episode_end", learner._episode_end),
                                                ("terminal_value", learner._terminal_value))}
        assert all(np.array_equal(data[k], reference[k].reshape(data[k].shape)) for k in reference)
        data["l"][:] = np.nan  # the caller's copy: the buffer does not change
        vf = expected
        tv = reference["terminal_value"] if cfg.violation == "penalty" else None
        for _ in range(cfg.iterations):
            y = n_step_targets(reference["l"], reference["z_next"], reference["terminated"],
                               reference["episode_end"], 0.95, cfg.n_step, vf, tv)
            vf = fit_quadratic(reference["z"], y, cfg.ridge, cfg.solver, cfg.structure, (1,), cfg.lower_bound)
        expected = vf if fit == 0 else polyak_average(expected, vf, cfg.polyak)
        assert np.array_equal(learner.fit().theta, expected.theta), fit
