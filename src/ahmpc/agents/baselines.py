"""The related-work horizon policies the paper cites, behind the :class:`~ahmpc.agents.HorizonPolicy` interface.

- :class:`IterativeDeepening`, after Krener ("Adaptive horizon model predictive control",
  IFAC 2018): every step, solve the MPC for the horizons of a grid in increasing order and
  keep the first whose solution passes a Lyapunov-type decrease test on the terminal cost
  (the value function); the core is :func:`iterative_deepening`.
- :class:`SupervisedHorizon`, after Gardezi and Hasan (IEEE Access 2018): a small regressor
  from the horizon env's observation to a horizon, trained offline on states labelled
  with their best horizon (:func:`label_best_horizons`, :func:`fit_supervised_predictor`).

**Interface extension for policies that solve the MPC themselves.** ``horizon(obs) -> int``
stays the only call a rollout makes, so both policies run in today's rollout unchanged.
Iterative deepening needs the state behind ``obs`` and the MPC, so it is built *bound to
its env* (``IterativeDeepening(env, ...)``: it reads ``env.plant``, ``env.u_prev``,
``env.warm``, ``env.theta`` and ``env.mpc``, and ignores ``obs``) and after every call
exposes ``last_choice``, a :class:`HorizonChoice` with the chosen ``N``, every horizon
tried and their summed measured solve time. The rollout then charges every solve: the
step's computation cost is ``choice.computation_cost(lambda_N) = lambda_N * sum(tried)``
(not ``lambda_N * N``) and its solve time ``choice.solve_time_s``. The env's own solve of
the chosen ``N`` would repeat the policy's last solve exactly (same state, warm start and
parameters; the MPC is stateless and the solvers deterministic), so the policy also exposes
``last_solve`` (that solve's record and warm start) and the rollout hands it to the env,
which takes it instead of solving again (:meth:`ahmpc.envs.horizon.HorizonEnv.step_horizon`,
``solved``). The rollout does both after ``policy.horizon``
(:func:`ahmpc.rollout.runner.closed_loop`).

**The decrease test** (:func:`decrease_margin`), with ``V`` the MPC's terminal cost,
``l`` its stage cost, ``gamma`` its discount and ``alpha in (0, 1]``:
``V(z_k) - gamma V(z_{k+1}) >= alpha l(x_k, u_k, p_k)``, the discounted form of Krener's
``V(x) - V(x+) >= alpha l(x, u)`` (with ``gamma = 1`` they agree; an exact discounted
cost-to-go meets it with equality for ``alpha = 1``). Krener checks it along a terminal
feedback ``kappa`` run for a few steps beyond the horizon's end; given ``terminal_feedback``
that is done here (``extra_steps`` steps from ``x_N`` at the terminal parameters
``p_N``). Our systems have no terminal feedback (the value function is learned, not
designed with a controller), so by default the test is applied to the last predicted step
of the solution itself (``x_{N-1}, u_{N-1} -> x_N``): the terminal cost must decrease
along the MPC's own last move. If no horizon of the grid passes, the largest is used.

**The best-horizon label** (:func:`label_best_horizons`): at a state, solve every horizon of
the grid; the label is the smallest ``N`` whose first input ``u0`` lies within ``tol`` of the
longest horizon's, in the infinity norm scaled by the input range ``u_ub - u_lb``. States
come from closed-loop runs of a behaviour policy (default: the longest horizon of the grid)
on episodes the caller supplies, which must come from their own seed stream (never the
validation, test or evaluation sets).

**The regressor**: scikit-learn's ``MLPRegressor`` (two hidden layers of 32 by default)
behind a ``StandardScaler``, fitted to the label with the seed given; predictions are
snapped to the nearest horizon of the grid. A study fits one per value-function replicate
(its own labelling episodes, value function and seed); the replicates' predictors are saved
together as arrays and a JSON header (safetensors, :mod:`ahmpc.artifacts`;
:func:`save_predictors`, :func:`load_predictors`): loading rebuilds the scikit-learn objects
around them and executes nothing from the file.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ahmpc.agents import FixedHorizon, HorizonPolicy
from ahmpc.artifacts import ArtifactError, read_tensors, write_tensors
from ahmpc.envs.horizon import decrease_margin  # the test on one solve, also a learner's observation
from ahmpc.mpc import MPC, SolveRecord, WarmStart
from ahmpc.value_function import QuadraticValueFunction


# ------------------------------------------------------------------------ iterative deepening
@dataclass(frozen=True)
class HorizonChoice:
    """What a solving policy did in one step.

    Attributes:
        N: the horizon applied.
        tried: every horizon solved this step, in order (the last is ``N``).
        solve_time_s: summed measured wall time of those solves.
        passed: whether ``N`` passed the decrease test (``False``: none did; ``N`` is the largest).
    """

    N: int
    tried: tuple[int, ...]
    solve_time_s: float
    passed: bool

    @property
    def horizon_sum(self) -> int:
        """Sum of the horizons solved: what the computation cost charges."""
        return int(sum(self.tried))

    def computation_cost(self, lambda_N: float) -> float:
        """``lambda_N * sum(tried)``: the step's computation cost with every solve charged."""
        return float(lambda_N) * self.horizon_sum


def _check_grid(horizons: Sequence[int], horizon_max: int) -> tuple[int, ...]:
    grid = tuple(int(N) for N in horizons)
    if not grid or any(b <= a for a, b in zip(grid, grid[1:])):
        raise ValueError(f"horizons must be a non-empty strictly increasing grid, got {list(horizons)}")
    if grid[0] < 1 or grid[-1] > horizon_max:
        raise ValueError(f"horizons must lie in [1, {horizon_max}], got {list(horizons)}")
    return grid


def iterative_deepening(mpc: MPC, x0: np.ndarray, u_prev: np.ndarray, stage_parameters: Callable[[int], np.ndarray],
                        theta: np.ndarray, warm: WarmStart | None, horizons: Sequence[int], alpha: float,
                        terminal_feedback: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                        extra_steps: int = 1) -> tuple[HorizonChoice, SolveRecord, WarmStart]:
    """Solve the horizons of ``horizons`` in increasing order; stop at the first that passes.

    Args:
        mpc: the variable-horizon MPC.
        x0, u_prev: measured state and last applied input.
        stage_parameters: ``N -> P_stage`` (rows ``0..N``), e.g. ``plant.mpc_parameters``.
        theta: terminal-cost weights (the value function the test is made on).
        warm: the warm start every candidate solve starts from (the previous step's solution).
        horizons: strictly increasing grid.
        alpha: decrease factor in ``(0, 1]``.
        terminal_feedback, extra_steps: Krener's terminal-feedback test (see :func:`decrease_margin`).

    Returns:
        The choice, and the solve record and warm start of the chosen horizon. A failed solve
        does not pass.
    """
    grid = _check_grid(horizons, mpc.horizon_max)
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha!r}")
    if extra_steps < 1:
        raise ValueError(f"extra_steps must be >= 1, got {extra_steps!r}")
    if theta is None or not np.any(np.asarray(theta)):
        raise ValueError("iterative deepening tests a decrease of the value function: it needs one (theta is zero)")
    tried, solve_time = [], 0.0
    for N in grid:
        P_stage = stage_parameters(N)
        record, new_warm = mpc.solve(N, x0, u_prev, P_stage, theta, warm)
        tried.append(N)
        solve_time += record.solve_time_s
        if record.success and decrease_margin(mpc, record, P_stage, theta, alpha, terminal_feedback, extra_steps) >= 0:
            return HorizonChoice(N, tuple(tried), solve_time, True), record, new_warm
    return HorizonChoice(grid[-1], tuple(tried), solve_time, False), record, new_warm


@dataclass
class IterativeDeepening:
    """Krener's adaptive horizon as a horizon policy bound to its env (see the module docstring).

    ``horizon(obs)`` reads the env's current state, warm start and value function, runs
    :func:`iterative_deepening` and keeps the result in ``last_choice`` for the rollout.
    """

    env: Any  # ahmpc.envs.horizon.HorizonEnv (not imported: agents must not depend on envs at import)
    horizons: Sequence[int]
    alpha: float
    terminal_feedback: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    extra_steps: int = 1
    name: str = "iterative deepening"
    last_choice: HorizonChoice | None = field(default=None, init=False)
    last_solve: tuple[SolveRecord, WarmStart] | None = field(default=None, init=False, repr=False)  # the chosen N's

    def __post_init__(self) -> None:
        self.horizons = _check_grid(self.horizons, self.env.mpc.horizon_max)

    def horizon(self, obs: np.ndarray) -> int:
        env = self.env
        choice, record, warm = iterative_deepening(env.mpc, env.plant.x, env.u_prev, env.plant.mpc_parameters, env.theta,
                                                   env.warm, self.horizons, self.alpha, self.terminal_feedback,
                                                   self.extra_steps)
        self.last_choice, self.last_solve = choice, (record, warm)
        return choice.N


# ------------------------------------------------------------------ supervised horizon predictor
PREDICTOR_KIND, PREDICTOR_VERSION = "supervised horizon predictor", 2  # header of a saved file (one predictor per replicate)
def label_best_horizons(env: Any, episodes: Sequence[dict], horizons: Sequence[int], tol: float,
                        behaviour: HorizonPolicy | None = None, max_steps: int | None = None) -> pd.DataFrame:
    """States of closed-loop runs labelled with their best horizon (see the module docstring).

    Args:
        env: a :class:`~ahmpc.envs.horizon.HorizonEnv` (with the value function the predictor will run with).
        episodes: stored episode specs to run (their own seed stream).
        horizons: the grid; its largest is the reference.
        tol: tolerance on ``max |u0_N - u0_ref| / (u_ub - u_lb)``.
        behaviour: the policy that drives the closed loop (default the reference horizon).
        max_steps: cut every episode after this many steps (``None``: run it to its end).

    Returns:
        One row per visited state: ``episode``, ``t``, ``obs_0..``, ``du_N<N>`` (the scaled
        deviation of each horizon's ``u0``) and ``N_best``. A failed solve never gets the
        label; a state whose reference solve fails is left out.
    """
    grid = _check_grid(horizons, env.mpc.horizon_max)
    if env.learner is not None:
        raise ValueError("label with a fixed value function: the env's learner would refit during labelling")
    if not tol >= 0:
        raise ValueError(f"tol must be >= 0, got {tol!r}")
    behaviour = behaviour or FixedHorizon(grid[-1])
    model = env.plant.model
    scale = np.where(np.isfinite(model.u_ub - model.u_lb), model.u_ub - model.u_lb, 1.0)
    rows = []
    for i, episode in enumerate(episodes):
        obs, _ = env.reset(options={"episode": episode})
        t = 0
        while max_steps is None or t < max_steps:
            plant = env.plant
            records = {N: env.mpc.solve(N, plant.x, env.u_prev, plant.mpc_parameters(N), env.theta, env.warm)[0]
                       for N in grid}
            ref = records[grid[-1]]
            if ref.success:
                du = {N: float(np.max(np.abs(r.u0 - ref.u0) / scale)) if r.success else np.inf
                      for N, r in records.items()}
                row = {"episode": i, "t": t, **{f"obs_{j}": float(v) for j, v in enumerate(obs)},
                       **{f"du_N{N}": du[N] for N in grid}, "N_best": min(N for N in grid if du[N] <= tol)}
                rows.append(row)
            obs, _, terminated, truncated, _ = env.step_horizon(int(behaviour.horizon(obs)))
            t += 1
            if terminated or truncated:
                break
    return pd.DataFrame(rows)


@dataclass
class SupervisedHorizonModel:
    """A fitted observation -> horizon regressor; predictions snapped to the horizon grid."""

    pipeline: Any  # sklearn.pipeline.Pipeline
    features: tuple[str, ...]
    horizons: tuple[int, ...]

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Horizons for the rows of ``X`` (columns in the order of ``features``)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[1] != len(self.features):
            raise ValueError(f"predictor expects {len(self.features)} features, got {X.shape[1]}")
        grid = np.asarray(self.horizons)
        return grid[np.argmin(np.abs(self.regress(X)[:, None] - grid[None, :]), axis=1)]

    def regress(self, X: np.ndarray) -> np.ndarray:
        """The pipeline's ``predict`` of the float rows ``X``, bit for bit, without scikit-learn's
        input validation on every call (most of a closed-loop step's time outside the solver at
        short horizons): the scaler's centring and scaling as ``StandardScaler.transform`` does
        them, then the network's own forward pass (``_forward_pass_fast`` without its check)."""
        scaler, mlp = self.pipeline.named_steps["standardscaler"], self.pipeline.named_steps["mlpregressor"]
        Z = np.array(X, dtype=float)
        Z -= scaler.mean_
        Z /= scaler.scale_
        return mlp._forward_pass_fast(Z, check_input=False).ravel()

    def _tensors(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The scaler's and the network's arrays, and what rebuilds them (:func:`save_predictors`)."""
        scaler, mlp = self.pipeline.named_steps["standardscaler"], self.pipeline.named_steps["mlpregressor"]
        tensors = {"scaler/mean": scaler.mean_, "scaler/scale": scaler.scale_, "scaler/var": scaler.var_}
        for i, (W, b) in enumerate(zip(mlp.coefs_, mlp.intercepts_)):
            tensors[f"layer{i}/weight"], tensors[f"layer{i}/bias"] = W, b
        header = {"features": list(self.features), "horizons": [int(N) for N in self.horizons],
                  "layers": len(mlp.coefs_), "hidden_layer_sizes": [int(n) for n in np.atleast_1d(mlp.hidden_layer_sizes)],
                  "activation": mlp.activation, "out_activation": mlp.out_activation_,
                  "n_samples_seen": int(scaler.n_samples_seen_)}
        return tensors, header

    @classmethod
    def _rebuild(cls, tensors: dict[str, np.ndarray], h: dict[str, Any]) -> SupervisedHorizonModel:
        """The model :meth:`_tensors` describes (scikit-learn's scaler and regressor around the arrays)."""
        from sklearn.neural_network import MLPRegressor
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        layers = [(tensors[f"layer{i}/weight"], tensors[f"layer{i}/bias"]) for i in range(int(h["layers"]))]
        scaler = StandardScaler()
        scaler.mean_, scaler.scale_, scaler.var_ = tensors["scaler/mean"], tensors["scaler/scale"], tensors["scaler/var"]
        scaler.n_features_in_, scaler.n_samples_seen_ = len(h["features"]), h["n_samples_seen"]
        mlp = MLPRegressor(hidden_layer_sizes=tuple(h["hidden_layer_sizes"]), activation=h["activation"])
        mlp.coefs_, mlp.intercepts_ = [W for W, _ in layers], [b for _, b in layers]
        mlp.n_layers_, mlp.n_outputs_, mlp.out_activation_ = len(layers) + 1, layers[-1][0].shape[1], h["out_activation"]
        mlp.n_features_in_ = len(h["features"])
        widths = [scaler.mean_.shape[0], *(W.shape[0] for W, _ in layers[1:]), mlp.n_outputs_]
        if (any(W.shape != (a, b) or bias.shape != (b,) for (W, bias), a, b in zip(layers, widths, widths[1:]))
                or widths[0] != len(h["features"]) or mlp.n_outputs_ != 1):
            raise ValueError(f"array shapes {[W.shape for W, _ in layers]} do not chain from "
                             f"{len(h['features'])} features to one output")
        return cls(make_pipeline(scaler, mlp), tuple(h["features"]), tuple(int(N) for N in h["horizons"]))


def save_predictors(path: str | Path, models: Sequence[SupervisedHorizonModel]) -> Path:
    """One safetensors file (:mod:`ahmpc.artifacts`) holding the predictors of replicates
    ``0, 1, ...`` in order: replicate ``r``'s arrays under ``r<r>/``, and in the header what
    rebuilds each and the scikit-learn version. Identical models give identical bytes."""
    import sklearn

    if not models:
        raise ValueError("no predictor to save")
    tensors, described = {}, []
    for r, model in enumerate(models):
        arrays, header = model._tensors()
        tensors.update({f"r{r}/{name}": a for name, a in arrays.items()})
        described.append(header)
    return write_tensors(path, tensors, {"kind": PREDICTOR_KIND, "version": PREDICTOR_VERSION,
                                         "replicates": described, "sklearn": sklearn.__version__})


def load_predictors(path: str | Path) -> list[SupervisedHorizonModel]:
    """The predictors of a file written by :func:`save_predictors`, by replicate (predictions as
    the fitted ones', nothing in the file executed). A missing, foreign or inconsistent file is
    an :class:`~ahmpc.artifacts.ArtifactError` naming it."""
    path = Path(path)
    tensors, h = read_tensors(path, PREDICTOR_KIND, PREDICTOR_VERSION)
    models = []
    try:
        for r, described in enumerate(h["replicates"]):
            prefix = f"r{r}/"
            models.append(SupervisedHorizonModel._rebuild(
                {name[len(prefix):]: a for name, a in tensors.items() if name.startswith(prefix)}, described))
        if not models:
            raise ValueError("no replicate in the file")
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise ArtifactError(f"{path}: inconsistent supervised predictor ({type(exc).__name__}: {exc})") from None
    return models


def fit_supervised_predictor(frame: pd.DataFrame, seed: int, hidden: Sequence[int] = (32, 32),
                             max_iter: int = 2000, features: Sequence[str] | None = None,
                             horizons: Sequence[int] | None = None) -> SupervisedHorizonModel:
    """Fit the regressor from the feature columns of ``frame`` to its ``N_best`` column.

    Args:
        frame: labelled states (:func:`label_best_horizons`).
        seed: the regressor's ``random_state`` (weight initialisation, shuffling).
        hidden: hidden layer widths.
        max_iter: optimiser epochs.
        features: feature columns (default every ``obs_*`` column, in order).
        horizons: the grid predictions snap to (default the labels' distinct values).
    """
    from sklearn.neural_network import MLPRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if "N_best" not in frame.columns:
        raise ValueError(f"labelled frame lacks column 'N_best'; it has {list(frame.columns)}")
    features = tuple(features) if features is not None else tuple(c for c in frame.columns if c.startswith("obs_"))
    missing = [c for c in features if c not in frame.columns]
    if not features or missing:
        raise ValueError(f"labelled frame lacks feature column(s) {missing or ['obs_*']}")
    if len(frame) < 2:
        raise ValueError(f"need at least 2 labelled states, got {len(frame)}")
    grid = tuple(sorted(int(N) for N in (horizons if horizons is not None else frame["N_best"].unique())))
    pipeline = make_pipeline(StandardScaler(), MLPRegressor(hidden_layer_sizes=tuple(hidden), max_iter=max_iter,
                                                            random_state=int(seed)))
    pipeline.fit(frame[list(features)].to_numpy(dtype=float), frame["N_best"].to_numpy(dtype=float))
    return SupervisedHorizonModel(pipeline, features, grid)


@dataclass
class SupervisedHorizon:
    """The supervised predictor as a horizon policy: ``horizon(obs)`` is its snapped prediction."""

    model: SupervisedHorizonModel
    name: str = "supervised"

    def horizon(self, obs: np.ndarray) -> int:
        return int(self.model.predict(np.asarray(obs, dtype=float)[None, :])[0])
