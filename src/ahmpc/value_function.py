"""Quadratic terminal value function, n-step Bellman targets and fitted value iteration.

docs/design.md §3 (paper sections 2.2 and 3.2). The value function of the MPC's terminal cost is a
full quadratic in ``z = [x, p]``::

    V(z) = z' P z + q' z + c,    P symmetric positive semidefinite,

PSD so that the MPC stays convex in its terminal cost. It is learned by fitted value
iteration: n-step Bellman targets are computed with the current fit, a new fit is obtained by
least squares under the constraint ``P >= 0`` (cvxpy), and this is repeated.

Design choices, each a parameter of ``params.yaml`` (``value_function``) and scored by the stage
``ablations`` (``docs/design_choices.md``):

* ``structure``: ``full`` (every cross term of ``P``) or ``diagonal`` (``P`` diagonal, ``>= 0``:
  the authors' variant), a constraint of :func:`fit_quadratic`;
* ``polyak``: a refit of :class:`ValueFunctionLearner` moves the parameters ``theta`` only part
  of the way, ``theta <- polyak * theta_fit + (1 - polyak) * theta`` (1: replacement);
* ``violation``: a transition that violated a constraint ends its target with no continuation
  (``none``) or with a terminal value (``penalty``): the constraint cost the horizon env charges
  for it, ``lambda_C (t_max - t)`` (:func:`ahmpc.envs.horizon.horizon_cost`), which the env
  hands to :meth:`ValueFunctionLearner.add` as ``terminal_value``;
* ``lower_bound``: ``none`` (``V`` may take any value off the data) or ``zero``: ``V >= 0`` for
  every ``z``, the property of a cost-to-go whose stage costs are nonnegative, written as the
  homogenised matrix ``[[P, q/2], [q'/2, c]] >= 0`` (without it a fit may have ``P = 0`` along a
  direction with ``q != 0``, unbounded below, and the MPC drives along it: docs/design_choices.md);
* ``fit_mode`` (``joint`` / ``offline``) is the data collection's (:mod:`ahmpc.collect`).

Public interface (other modules rely on it):

* :func:`n_params` -- length of the flat parameter vector ``theta`` the MPC receives.
* :class:`QuadraticValueFunction` -- immutable ``(P, q, c)`` with evaluation and (de)serialisation.
* :func:`n_step_targets` -- vectorised n-step Bellman targets, cut at episode ends.
* :func:`fit_quadratic` -- PSD-constrained least-squares fit, reduced to the normal equations.
* :func:`polyak_average` -- the smoothed update of the parameters.
* :class:`ValueFunctionLearner` -- transition buffer plus periodic refitting.
"""

from __future__ import annotations

import functools
import json
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cvxpy as cp
import numpy as np

from ahmpc.config import Config, ValueFunctionConfig
from ahmpc.tally import TALLY

__all__ = [
    "QuadraticValueFunction",
    "ValueFunctionLearner",
    "fit_quadratic",
    "homogenised",
    "n_params",
    "n_step_targets",
    "polyak_average",
]

STRUCTURES = ("full", "diagonal")  # value_function.structure
LOWER_BOUNDS = ("none", "zero")  # value_function.lower_bound

# A z column whose std is below this (relative to max(1, |mean|)) is treated as constant.
_STD_FLOOR = 1e-8
# Same for the targets y.
_Y_STD_FLOOR = 1e-12
# Relative tolerance used when validating symmetry / positive semidefiniteness of P.
_PSD_RTOL = 1e-8


def n_params(nz: int) -> int:
    """Length of :attr:`QuadraticValueFunction.theta` for a ``nz``-dimensional ``z``."""
    if nz < 1:
        raise ValueError(f"nz must be >= 1, got {nz}")
    return nz * nz + nz + 1


# --------------------------------------------------------------------------------------------
# The value function
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)  # eq=False: element-wise numpy equality has no truth value
class QuadraticValueFunction:
    """V(z) = z' P z + q' z + c, P symmetric positive semidefinite.

    The arrays are copied to float64 and made read-only on construction, so an instance can be
    shared freely (e.g. between the learner and an MPC) without defensive copies.

    Attributes:
        P: ``(nz, nz)`` symmetric PSD matrix.
        q: ``(nz,)`` linear coefficients.
        c: constant offset.
    """

    P: np.ndarray
    q: np.ndarray
    c: float

    def __post_init__(self) -> None:
        P = np.array(self.P, dtype=np.float64)
        q = np.array(self.q, dtype=np.float64).reshape(-1)
        c = float(self.c)
        if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] < 1:
            raise ValueError(f"P must be a square (nz, nz) matrix with nz >= 1, got shape {P.shape}")
        nz = P.shape[0]
        if q.shape != (nz,):
            raise ValueError(f"q must have shape ({nz},) to match P, got {q.shape}")
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(q)) and np.isfinite(c)):
            raise ValueError("P, q and c must be finite")
        scale = max(1.0, float(np.max(np.abs(P))))
        if np.max(np.abs(P - P.T)) > _PSD_RTOL * scale:
            raise ValueError("P must be symmetric")
        # Exact symmetry so the quadratic form and theta are unambiguous.
        P = 0.5 * (P + P.T)
        min_eig = float(np.linalg.eigvalsh(P)[0])
        if min_eig < -_PSD_RTOL * scale:
            raise ValueError(f"P must be positive semidefinite, smallest eigenvalue {min_eig:.3e}")
        P.flags.writeable = False
        q.flags.writeable = False
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "c", c)

    @property
    def nz(self) -> int:
        """Dimension of ``z``."""
        return int(self.P.shape[0])

    @classmethod
    def zero(cls, nz: int) -> QuadraticValueFunction:
        """The all-zero function, meaning "no value function" (no terminal cost)."""
        n_params(nz)  # validates nz
        return cls(P=np.zeros((nz, nz)), q=np.zeros(nz), c=0.0)

    @functools.cached_property
    def theta(self) -> np.ndarray:
        """Flat float64 vector ``[P.ravel() (row major), q, c]`` of length ``n_params(nz)``.

        This is the layout in which the MPC receives the value function as NLP parameters
        (every closed-loop step asks for it): computed once, read-only like ``P`` and ``q``.
        """
        theta = np.concatenate([self.P.ravel(order="C"), self.q, [self.c]]).astype(np.float64)
        theta.flags.writeable = False
        return theta

    @classmethod
    def from_theta(cls, theta: np.ndarray, nz: int) -> QuadraticValueFunction:
        """Inverse of :attr:`theta`."""
        theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        if theta.shape != (n_params(nz),):
            raise ValueError(f"theta must have length n_params({nz}) = {n_params(nz)}, got {theta.size}")
        P = theta[: nz * nz].reshape(nz, nz)
        q = theta[nz * nz : nz * nz + nz]
        return cls(P=P, q=q, c=float(theta[-1]))

    def __call__(self, z: np.ndarray) -> np.ndarray | float:
        """Evaluate V: ``z`` of shape ``(nz,)`` gives a float, ``(n, nz)`` gives an ``(n,)`` array."""
        z = np.asarray(z, dtype=np.float64)
        nz = self.nz
        if z.shape == (nz,):
            return float(z @ self.P @ z + self.q @ z + self.c)
        if z.ndim == 2 and z.shape[1] == nz:
            return np.einsum("ni,ij,nj->n", z, self.P, z) + z @ self.q + self.c
        raise ValueError(f"z must have shape ({nz},) or (n, {nz}), got {z.shape}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable representation (plain lists and floats)."""
        return {"nz": self.nz, "P": self.P.tolist(), "q": self.q.tolist(), "c": self.c}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> QuadraticValueFunction:
        """Inverse of :meth:`to_dict`."""
        try:
            vf = cls(P=np.asarray(d["P"], dtype=np.float64), q=np.asarray(d["q"], dtype=np.float64), c=d["c"])
        except KeyError as e:
            raise ValueError(f"value function dict is missing key {e.args[0]!r}") from None
        if "nz" in d and int(d["nz"]) != vf.nz:
            raise ValueError(f"value function dict says nz={d['nz']} but P is {vf.nz}x{vf.nz}")
        return vf

    def save(self, path: str | Path) -> None:
        """Write as JSON (parent directories are created)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> QuadraticValueFunction:
        """Read a file written by :meth:`save`.

        Raises:
            FileNotFoundError: if ``path`` does not exist (the message names the path).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"value function file not found: {path}")
        return cls.from_dict(json.loads(path.read_text()))


# --------------------------------------------------------------------------------------------
# n-step Bellman targets
# --------------------------------------------------------------------------------------------


def _checked_transitions(l: np.ndarray, z_next: np.ndarray, terminated: np.ndarray, episode_end: np.ndarray,
                         gamma: float, n: int, terminal_value: np.ndarray | None) -> tuple[np.ndarray, ...]:
    """The arrays of :func:`n_step_targets` as float64 / bool of one length ``T`` (``z_next``
    ``(T, nz)``, ``terminal_value`` zeros if ``None``), checked with ``gamma`` and ``n``."""
    l = np.asarray(l, dtype=np.float64).reshape(-1)
    T = l.shape[0]
    z_next = np.asarray(z_next, dtype=np.float64)
    if z_next.ndim == 1:
        z_next = z_next[:, None]
    terminated = np.asarray(terminated, dtype=bool).reshape(-1)
    episode_end = np.asarray(episode_end, dtype=bool).reshape(-1)
    if z_next.ndim != 2 or z_next.shape[0] != T or terminated.shape != (T,) or episode_end.shape != (T,):
        raise ValueError(
            "l, z_next, terminated and episode_end must have the same length, got "
            f"{T}, {z_next.shape}, {terminated.shape}, {episode_end.shape}"
        )
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if terminal_value is None:
        terminal_value = np.zeros(T)
    terminal_value = np.asarray(terminal_value, dtype=np.float64).reshape(-1)
    if terminal_value.shape != (T,) or not np.all(np.isfinite(terminal_value)):
        raise ValueError(f"terminal_value must be {T} finite numbers, got shape {terminal_value.shape}")
    return l, z_next, terminated, episode_end, terminal_value


def n_step_targets(
    l: np.ndarray,
    z_next: np.ndarray,
    terminated: np.ndarray,
    episode_end: np.ndarray,
    gamma: float,
    n: int,
    V: Callable[[np.ndarray], np.ndarray],
    terminal_value: np.ndarray | None = None,
) -> np.ndarray:
    """n-step Bellman targets ``y_t = sum_{i<n'} gamma^i l_{t+i} + gamma^{n'} V(z_next_{t+n'-1})``.

    When transition ``t+n'-1`` terminated, ``V(z_next)`` is replaced by its ``terminal_value``
    (default 0: no continuation; a violation penalty otherwise, see the module docstring).

    Arrays are aligned per transition ``t`` (in time order, episodes concatenated):

    * ``l[t]``: stage cost label of transition ``t``;
    * ``z_next[t]``: the ``z`` after transition ``t``, shape ``(T, nz)`` (a 1-D array is read as
      ``nz = 1``);
    * ``terminated[t]``: transition ``t`` ended its episode by termination (constraint violation
      or goal): no bootstrap;
    * ``episode_end[t]``: transition ``t`` is the last of its episode for any reason
      (termination, time-out truncation, or the data simply ending mid-episode).

    ``n' = min(n, number of transitions left in t's episode from t)``, so a window never reaches
    into the next episode. A window ended by a truncation (episode end but not terminated)
    bootstraps from ``z_next`` of its last transition. The final transition of the array is always
    treated as an episode end (bootstrap unless terminated), which is how a buffer that stops
    mid-episode is handled. A terminated transition is always treated as an episode end.

    Args:
        l, z_next, terminated, episode_end: per-transition data, length ``T``.
        gamma: discount factor in ``(0, 1]``.
        n: maximal window length, ``>= 1``.
        V: value function, called once on an ``(T, nz)`` array, returning ``(T,)``.
        terminal_value: ``(T,)`` value after a terminated transition (read only there);
            ``None``: zeros.

    Returns:
        ``(T,)`` float64 array of targets.

    The cost is ``O(T * n)`` numpy work with a Python loop over the ``n`` window offsets only.
    """
    return NStepTargets(l, z_next, terminated, episode_end, gamma, n, terminal_value)(V)


class NStepTargets:
    """The n-step targets of :func:`n_step_targets` on one buffer, for any value function: the
    windows and their discounted cost sums (which do not depend on ``V``) are computed once,
    each call adds a value function's bootstrap. Fitted value iteration calls it once per
    sweep on the same buffer; the targets are the same numbers as :func:`n_step_targets`'."""

    def __init__(self, l: np.ndarray, z_next: np.ndarray, terminated: np.ndarray, episode_end: np.ndarray,
                 gamma: float, n: int, terminal_value: np.ndarray | None = None) -> None:
        l, z_next, terminated, episode_end, terminal_value = _checked_transitions(l, z_next, terminated,
                                                                                  episode_end, gamma, n, terminal_value)
        self.T = T = l.shape[0]
        self.z_next, self.terminated, self.terminal_value, self.gamma = z_next, terminated, terminal_value, gamma
        if T == 0:
            return
        ends = episode_end | terminated
        ends[-1] = True
        t = np.arange(T)
        end_idx = np.flatnonzero(ends)
        # Last transition of t's episode: the first end at or after t.
        episode_last = end_idx[np.searchsorted(end_idx, t, side="left")]
        self.last = last = np.minimum(t + (n - 1), episode_last)  # last transition of t's window
        self.length = length = last - t + 1  # n'

        # Discounted window sums, accumulated over the n offsets (never a T*n Python loop).
        acc = np.zeros(T)
        for k in range(n):
            active = k < length
            if not active.any():
                break
            idx = np.minimum(t + k, T - 1)
            acc += np.where(active, gamma**k * l[idx], 0.0)
        self.window_sums = acc

    def __call__(self, V: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """The ``(T,)`` targets with ``V``, called once on all successors ``z_next``."""
        T = self.T
        if T == 0:
            return np.zeros(0)
        # Evaluate V once on all successors; a window's bootstrap is V at its last successor.
        v_next = np.asarray(V(self.z_next), dtype=np.float64).reshape(-1)
        if v_next.shape != (T,):
            raise ValueError(f"V must map ({T}, nz) to ({T},), got shape {v_next.shape}")
        last = self.last
        bootstrap = np.power(self.gamma, self.length) * np.where(self.terminated[last], self.terminal_value[last],
                                                                 v_next[last])
        return self.window_sums + bootstrap


# --------------------------------------------------------------------------------------------
# PSD-constrained least-squares fit
# --------------------------------------------------------------------------------------------


@dataclass
class _FitProblem:
    """A cached, parametrised cvxpy problem for one ``nz`` (DPP: recompiling is avoided)."""

    problem: cp.Problem
    F: cp.Parameter  # square root of the regularised normal matrix
    g: cp.Parameter  # matching right-hand side
    P: cp.Expression  # normalised P (PSD; diagonal with a nonnegative diagonal for "diagonal")
    q: cp.Expression
    c: cp.Expression
    m: cp.Parameter | None = None  # mu / s of the normalisation, for the anchor constraints
    shifted: bool = False  # lower_bound "zero": the offset variable is c_n + y_mean / y_scale


_PROBLEMS: dict[tuple[int, str, tuple[int, ...], str], _FitProblem] = {}


def _check_structure(structure: str) -> None:
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {STRUCTURES}, got {structure!r}")


def _check_lower_bound(lower_bound: str) -> None:
    if lower_bound not in LOWER_BOUNDS:
        raise ValueError(f"lower_bound must be one of {LOWER_BOUNDS}, got {lower_bound!r}")


def homogenised(P: np.ndarray, q: np.ndarray, c: float) -> np.ndarray:
    """``H = [[P, q/2], [q'/2, c]]``: ``V(z) = [z; 1]' H [z; 1]``, so ``V >= 0`` for every ``z``
    if and only if ``H`` is positive semidefinite."""
    nz = P.shape[0]
    H = np.empty((nz + 1, nz + 1))
    H[:nz, :nz] = P
    H[:nz, nz] = H[nz, :nz] = 0.5 * np.asarray(q)
    H[nz, nz] = c
    return H


def _nonnegative(P_n: np.ndarray, q_n: np.ndarray, c_n: float, t: float, structure: str
                 ) -> tuple[np.ndarray, np.ndarray, float]:
    """The nearest ``(P_n, q_n, c_n)`` with ``V_n + t >= 0`` everywhere, exactly: the solver meets
    the cone only to its tolerance. ``full``: the homogenised matrix projected onto the PSD cone;
    ``diagonal``: ``P_n`` clipped at 0, no linear term where it is 0, and the offset raised to
    ``sum q_i^2 / (4 p_i)`` if below (which keeps ``P_n`` diagonal)."""
    if structure == "diagonal":
        p = np.maximum(np.diag(P_n), 0.0)
        flat = p <= 1e-12 * max(1.0, float(p.max(initial=0.0)))
        q_n = np.where(flat, 0.0, q_n)
        need = float(np.sum(np.where(flat, 0.0, q_n**2 / (4.0 * np.where(flat, 1.0, p)))))
        return np.diag(np.where(flat, 0.0, p)), q_n, max(c_n + t, need) - t
    nz = P_n.shape[0]
    w_eig, V_eig = np.linalg.eigh(homogenised(0.5 * (P_n + P_n.T), q_n, c_n + t))
    H = (V_eig * np.maximum(w_eig, 0.0)) @ V_eig.T
    return 0.5 * (H[:nz, :nz] + H[:nz, :nz].T), 2.0 * H[:nz, nz], float(H[nz, nz]) - t


def _raised_to_nonnegative(P: np.ndarray, q: np.ndarray, c: float) -> tuple[np.ndarray, float]:
    """``(P, c)`` unchanged if ``V(z) = z'Pz + q'z + c >= 0`` everywhere to rounding (the smallest
    eigenvalue of its homogenised matrix ``H`` is at least ``-r``, ``r = 10 eps ||H||_F``), else
    ``(P + d I, c + d)`` with ``d = r - lambda_min(H)``: the smallest shift of ``H`` by a multiple of
    the identity that makes it PSD, plus the rounding margin. Used after the anchor reset of
    :func:`fit_quadratic`, which moves ``q`` off the solver's solution by the solver's tolerance
    (about 1e-9); a rounding-level eigenvalue (-1e-15, as an eigen-decomposition of a PSD matrix
    returns) is left alone. ``P`` stays diagonal if it was; ``q`` is not touched."""
    H = homogenised(P, q, c)
    lam = float(np.linalg.eigvalsh(H)[0])
    r = 10.0 * np.finfo(float).eps * float(np.linalg.norm(H))
    if lam >= -r:
        return P, c
    d = r - lam
    return P + d * np.eye(P.shape[0]), c + d


def _triu(nz: int, structure: str = "full") -> tuple[np.ndarray, np.ndarray]:
    """Row/column indices of the free entries of ``P``: the upper triangle with the diagonal
    (``full``) or the diagonal only (``diagonal``)."""
    if structure == "diagonal":
        return np.arange(nz), np.arange(nz)
    return np.triu_indices(nz)


def _fit_problem(nz: int, structure: str, anchor: tuple[int, ...] = (), lower_bound: str = "none") -> _FitProblem:
    """The cvxpy problem ``min ||F w - g||^2`` with ``w = [free entries of P, q, c]``, ``P >= 0``
    and, for every ``i`` in ``anchor``, ``q_n[i] = 2 (P_n m)[i]`` (raw ``q[i] = 0``, see
    :func:`fit_quadratic`) with ``m = mu / s`` a parameter. ``lower_bound="zero"``: instead of
    ``P >= 0`` the homogenised matrix ``[[P_n, q_n/2], [q_n'/2, h]] >= 0`` with the offset
    variable ``h = c_n + y_mean / y_scale`` (``V >= 0`` in raw units; it implies ``P_n >= 0``);
    the caller shifts ``g`` to match, which keeps the problem DPP (no parameter times parameter)."""
    key = (nz, structure, tuple(anchor), lower_bound)
    if key in _PROBLEMS:
        return _PROBLEMS[key]
    rows, cols = _triu(nz, structure)
    n_feat = rows.size + nz + 1
    constraints: list = []
    # Constant selection matrix: triu(P) = S @ vec_C(P), so w is affine in the variables.
    S = np.zeros((rows.size, nz * nz))
    S[np.arange(rows.size), rows * nz + cols] = 1.0

    def triu_of(P: cp.Expression) -> cp.Expression:
        return S @ cp.vec(P, order="C")

    if lower_bound == "zero":
        H = cp.Variable((nz + 1, nz + 1), PSD=True)
        q: cp.Expression = 2.0 * H[:nz, nz]
        c: cp.Expression = cp.reshape(H[nz, nz], (1,), order="C")
        if structure == "diagonal":
            constraints += [H[i, j] == 0.0 for i in range(nz) for j in range(i + 1, nz)]
            d_h = cp.hstack([H[i, i] for i in range(nz)])
            P: cp.Expression = cp.diag(d_h)
            w = cp.hstack([d_h, q, c])
        else:
            P = H[:nz, :nz]
            w = cp.hstack([triu_of(P), q, c])
    elif structure == "diagonal":  # diagonal P is PSD iff its diagonal is nonnegative
        q = cp.Variable(nz)
        c = cp.Variable(1)
        d = cp.Variable(nz, nonneg=True)
        P = cp.diag(d)
        w = cp.hstack([d, q, c])
    else:
        q = cp.Variable(nz)
        c = cp.Variable(1)
        P = cp.Variable((nz, nz), PSD=True)
        w = cp.hstack([triu_of(P), q, c])
    F = cp.Parameter((n_feat, n_feat))
    g = cp.Parameter(n_feat)
    m = cp.Parameter(nz) if anchor else None
    idx = list(anchor)
    if anchor:
        constraints.append(q[idx] == 2.0 * (P @ m)[idx])
    problem = cp.Problem(cp.Minimize(cp.norm(F @ w - g, 2)), constraints)
    fp = _FitProblem(problem=problem, F=F, g=g, P=P, q=q, c=c, m=m, shifted=lower_bound == "zero")
    _PROBLEMS[key] = fp
    return fp


@functools.cache
def _installed_solvers() -> frozenset[str]:
    """cvxpy's installed solvers (asked once per process: each ask imports and probes them all)."""
    return frozenset(cp.installed_solvers())


def _solve(fp: _FitProblem, solver: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Solve with ``solver``, then the other installed fallbacks; raise RuntimeError if all fail."""
    installed = _installed_solvers()
    candidates = [solver] + [s for s in ("CLARABEL", "SCS") if s != solver and s in installed]
    errors: list[str] = []
    for name in candidates:
        try:
            # warm_start=False: the cached problem must not carry solver state from an
            # earlier fit, or a fit's result would depend on what ran before it in the process
            fp.problem.solve(solver=name, warm_start=False)
        except cp.error.SolverError as e:  # also raised for a solver that is not installed
            errors.append(f"{name}: {e}")
            continue
        status = fp.problem.status
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and fp.P.value is not None:
            if name != solver or status != cp.OPTIMAL:
                warnings.warn(
                    f"value function fit: solved by {name} with status {status!r}"
                    + (f" after failures: {'; '.join(errors)}" if errors else ""),
                    RuntimeWarning,
                    stacklevel=3,
                )
            return np.array(fp.P.value), np.array(fp.q.value), float(fp.c.value[0])
        errors.append(f"{name}: status {status!r}")
    raise RuntimeError(f"value function fit failed with every solver tried: {'; '.join(errors)}")


def fit_quadratic(
    z: np.ndarray,
    y: np.ndarray,
    ridge: float = 1e-6,
    solver: str = "CLARABEL",
    structure: str = "full",
    anchor: Sequence[int] = (),
    lower_bound: str = "none",
) -> QuadraticValueFunction:
    """Least-squares fit of ``V(z) = z'Pz + q'z + c`` to targets ``y`` with ``P`` PSD.

    ``anchor``: indices ``i`` whose linear coefficient ``q[i]`` is fixed at 0 (raw coordinates),
    so that with a diagonal ``P`` the fit is smallest at ``z[i] = 0`` (for the unicycle's
    relative-position features: at the reference point). In normalised coordinates this is the
    linear equality ``q_n[i] = 2 (P_n (mu / s))[i]`` (from step 4 below); the exact shortcut of
    step 3 is skipped, and ``q[i]`` is set to exactly 0 after mapping back (the solver meets
    the equality to its tolerance). With ``lower_bound="zero"`` as well, that reset comes after
    the exact projection and can move ``V``'s minimum below 0 by the solver's tolerance (about
    1e-9); then the homogenised matrix is raised by the smallest multiple of the identity that
    makes it PSD again (:func:`_raised_to_nonnegative`: ``P`` and ``c`` grow by that amount, ``q``
    keeps its zeros), so ``V >= 0`` holds exactly (to rounding) there too.

    With ``structure="diagonal"`` the cross terms of ``P`` are fixed at zero (then ``P >= 0``
    means a nonnegative diagonal); normalisation is a diagonal congruence, so a diagonal
    normalised ``P`` stays diagonal in raw coordinates.

    ``lower_bound="zero"``: the fit is constrained to ``V(z) >= 0`` for every ``z`` (a cost-to-go
    of nonnegative stage costs), i.e. the homogenised matrix ``[[P, q/2], [q'/2, c]]`` is PSD; in
    normalised coordinates ``V = y_scale V_n + y_mean``, so the constraint is
    ``[[P_n, q_n/2], [q_n'/2, c_n + y_mean / y_scale]] >= 0``. It implies ``P >= 0`` and that
    ``q`` lies in the range of ``P`` (no direction along which ``V`` falls without bound).

    Minimises ``mean((V(z_i) - y_i)^2)`` (in normalised coordinates, see below) plus
    ``ridge * (||P_n||_F^2 + ||q_n||^2)`` over all cross terms of ``P`` subject to ``P >= 0``.

    Steps, and why:

    1. Normalise ``z`` per dimension (mean/std) and ``y`` (mean/std) so that the problem is well
       conditioned whatever the units of the state; the ridge acts on these normalised
       coefficients ``P_n, q_n`` (not on the offset). A (numerically) constant ``z`` column is
       zeroed after centring and its coefficients are pinned to zero -- they cannot affect the
       fit, and leaving them free would make the solution non-unique.
    2. Build quadratic features and reduce the data to the normal equations
       ``A = Phi'Phi / N``, ``b = Phi'y / N``; with ``A + R = F'F`` (a symmetric square root) the
       objective is ``||F w - g||^2`` up to a constant, so cvxpy sees a problem whose size is the
       number of features, not of samples.
    3. Solve with ``P_n`` a cvxpy PSD variable (problem cached per ``nz``), minimising the norm
       ``||F w - g||`` rather than its square so that the solver's tolerance applies to the
       residual itself. Shortcut: if the unconstrained minimiser already has ``P_n >= 0`` it is
       the answer, computed exactly by linear algebra.
    4. Map back to raw coordinates exactly: with ``z_n = D (z - mu)``, ``D = diag(1/s)``,
       ``P = s_y D P_n D`` (a congruence, so PSD is preserved), ``q = s_y D q_n - 2 P mu``,
       ``c = mu'P mu - s_y q_n'D mu + s_y c_n + m_y``.

    Args:
        z: ``(N, nz)`` inputs (a 1-D array is read as ``nz = 1``).
        y: ``(N,)`` targets.
        ridge: ``>= 0`` penalty on normalised coefficients.
        solver: cvxpy solver name; if it fails, the other installed of CLARABEL / SCS are tried
            (with a RuntimeWarning).
        structure: ``full`` or ``diagonal`` (see above).
        anchor: feature indices with ``q[i] = 0`` (see above); empty: no constraint.
        lower_bound: ``none`` or ``zero`` (see above).

    Raises:
        ValueError: on bad shapes or non-finite data.
        RuntimeError: if every solver failed.
    """
    return QuadraticDesign(z, ridge, structure, anchor, lower_bound, n_targets=np.asarray(y).size).fit(y, solver)


class QuadraticDesign:
    """The part of :func:`fit_quadratic` that depends on ``z`` only (its normalisation, the
    features, the regularised normal matrix and its square root), computed once; :meth:`fit`
    fits targets ``y`` to it. Fitted value iteration fits new targets to the same buffer every
    sweep; each fit is the same numbers as :func:`fit_quadratic` on ``(z, y)``."""

    def __init__(self, z: np.ndarray, ridge: float = 1e-6, structure: str = "full", anchor: Sequence[int] = (),
                 lower_bound: str = "none", n_targets: int | None = None) -> None:
        z, anchor = _checked_design(z, ridge, structure, anchor, lower_bound, n_targets)
        self.z_shape, self.structure, self.anchor, self.lower_bound = z.shape, structure, anchor, lower_bound
        self.mu, self.s, self.constant, self.zn = _normalised_z(z)
        self.rows, self.cols = _triu(z.shape[1], structure)
        self.Phi, self.U, self.pos, self.lam, self.sqrt_lam, self.F = _normal_matrix(self.zn, self.constant, self.rows,
                                                                                     self.cols, ridge)

    def fit(self, y: np.ndarray, solver: str = "CLARABEL") -> QuadraticValueFunction:
        """The PSD-constrained fit to ``y`` (``(N,)``, finite), :func:`fit_quadratic`'s."""
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if y.shape[0] != self.z_shape[0]:
            raise ValueError(f"z must be (N, nz) and y (N,) with N >= 1, got {self.z_shape} and {y.shape}")
        if not np.all(np.isfinite(y)):
            raise ValueError("z and y must be finite")
        n = _Normalised(self.zn, *_normalised_y(y), self.mu, self.s, self.constant)
        g, w_free = _right_hand_side(self.Phi, n.yn, self.U, self.pos, self.lam, self.sqrt_lam)
        structure, anchor, lower_bound = self.structure, self.anchor, self.lower_bound
        P_n, q_n, c_n = _solve_normalised(n, self.rows, self.cols, self.F, g, w_free, solver, structure, anchor,
                                          lower_bound)
        return _to_raw(n, *_projected(n, P_n, q_n, c_n, structure, lower_bound), anchor, lower_bound)


def _checked_design(z: np.ndarray, ridge: float, structure: str, anchor: Sequence[int], lower_bound: str,
                    n_targets: int | None) -> tuple[np.ndarray, tuple[int, ...]]:
    """``z`` as ``(N, nz)`` and the sorted anchor indices, checked (:func:`fit_quadratic`);
    ``n_targets``: the number of targets to come, if known (checked against ``N`` first)."""
    z = np.asarray(z, dtype=np.float64)
    if z.ndim == 1:
        z = z[:, None]
    N = z.shape[0] if n_targets is None else n_targets
    if z.ndim != 2 or z.shape[0] != N or z.shape[0] < 1 or z.shape[1] < 1:
        raise ValueError(f"z must be (N, nz) and y (N,) with N >= 1, got {z.shape} and ({N},)")
    if not np.all(np.isfinite(z)):
        raise ValueError("z and y must be finite")
    if ridge < 0:
        raise ValueError(f"ridge must be >= 0, got {ridge}")
    _check_structure(structure)
    _check_lower_bound(lower_bound)
    nz = z.shape[1]
    anchor = tuple(sorted({int(i) for i in anchor}))
    if any(not 0 <= i < nz for i in anchor):
        raise ValueError(f"anchor indices must lie in 0..{nz - 1}, got {list(anchor)}")
    return z, anchor


@dataclass(frozen=True)
class _Normalised:
    """Step 1 of :func:`fit_quadratic`: ``zn = (z - mu) / s`` (constant columns zeroed) and
    ``yn = (y - y_mean) / y_scale``."""

    zn: np.ndarray
    yn: np.ndarray
    y_mean: float
    y_scale: float
    mu: np.ndarray
    s: np.ndarray
    constant: np.ndarray  # (nz,) bool: a numerically constant column of z


def _normalised_z(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``mu, s, constant, zn`` of step 1."""
    mu = z.mean(axis=0)
    std = z.std(axis=0)
    constant = std <= _STD_FLOOR * np.maximum(1.0, np.abs(mu))
    s = np.where(constant, 1.0, std)
    zn = (z - mu) / s
    zn[:, constant] = 0.0  # exact zeros: the mean is absorbed by the offset
    return mu, s, constant, zn


def _normalised_y(y: np.ndarray) -> tuple[np.ndarray, float, float]:
    """``yn, y_mean, y_scale`` of step 1."""
    y_mean = float(y.mean())
    y_std = float(y.std())
    y_scale = y_std if y_std > _Y_STD_FLOOR * max(1.0, abs(y_mean)) else 1.0
    return (y - y_mean) / y_scale, y_mean, y_scale


def _normal_matrix(zn: np.ndarray, constant: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                   ridge: float) -> tuple[np.ndarray, ...]:
    """Step 2 of :func:`fit_quadratic`, its part without the targets: the features ``Phi`` of
    ``w = [triu(P_n), q_n, c_n]``, the eigen-decomposition ``U, lam`` (``pos``: the eigenvalues
    kept, ``sqrt_lam``) of the regularised normal matrix ``M`` and ``F`` with ``F'F = M``."""
    N, nz = zn.shape
    # off-diagonal P entries appear twice in z'Pz
    off = rows != cols
    quad = zn[:, rows] * zn[:, cols]
    quad[:, off] *= 2.0
    Phi = np.hstack([quad, zn, np.ones((N, 1))])
    A = Phi.T @ Phi / N
    # Ridge on ||P_n||_F^2 (off-diagonals count twice) and ||q_n||^2; none on the offset.
    r = np.concatenate([np.where(off, 2.0 * ridge, ridge), np.full(nz, ridge), [0.0]])
    # Coefficients touching a constant column have zero features: pin them to zero.
    pinned = np.concatenate([constant[rows] | constant[cols], constant, [False]])
    r = np.where(pinned, max(ridge, 1.0), r)
    M = A + np.diag(r)
    # Symmetric square root via eigh (robust even if M is singular): w'Mw - 2b'w = ||Fw - g||^2 - const,
    # with g = lam^{-1/2} U'b; b lies in range(M) because b = Phi'y and R is PSD.
    lam, U = np.linalg.eigh(0.5 * (M + M.T))
    lam_tol = max(float(lam[-1]), 1.0) * 1e-14
    pos = lam > lam_tol
    sqrt_lam = np.sqrt(np.where(pos, lam, 0.0))
    F = sqrt_lam[:, None] * U.T
    return Phi, U, pos, lam, sqrt_lam, F


def _right_hand_side(Phi: np.ndarray, yn: np.ndarray, U: np.ndarray, pos: np.ndarray, lam: np.ndarray,
                     sqrt_lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 2 with the targets: ``g`` with ``||F w - g||^2 = w'Mw - 2b'w + const`` for
    ``b = Phi'yn / N``, and the unconstrained minimiser ``w_free``."""
    b = Phi.T @ yn / Phi.shape[0]
    g = np.where(pos, (U.T @ b) / np.where(pos, sqrt_lam, 1.0), 0.0)
    w_free = U @ np.where(pos, (U.T @ b) / np.where(pos, lam, 1.0), 0.0)  # pseudo-inverse of M
    return g, w_free


def _solve_normalised(n: _Normalised, rows: np.ndarray, cols: np.ndarray, F: np.ndarray, g: np.ndarray,
                      w_free: np.ndarray, solver: str, structure: str, anchor: tuple[int, ...],
                      lower_bound: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Step 3 of :func:`fit_quadratic`: ``P_n, q_n, c_n``. If the unconstrained minimiser already
    has ``P_n >= 0`` it is the constrained optimum too (convex problem, feasible unconstrained
    minimiser): taken, exactly, without cvxpy."""
    nz = n.zn.shape[1]
    P_free = np.zeros((nz, nz))
    P_free[rows, cols] = w_free[: rows.size]
    P_free[cols, rows] = w_free[: rows.size]
    t = n.y_mean / n.y_scale  # V >= 0 in raw units is V_n >= -t
    q_free, c_free = w_free[rows.size : rows.size + nz], float(w_free[-1])
    free_ok = (np.linalg.eigvalsh(homogenised(P_free, q_free, c_free + t))[0] >= 0.0 if lower_bound == "zero"
               else np.linalg.eigvalsh(P_free)[0] >= 0.0)
    if not anchor and free_ok:
        return P_free, q_free, c_free
    fp = _fit_problem(nz, structure, anchor, lower_bound)
    fp.F.value = F
    # ||F w - g|| with w's offset h = c_n + t: F w - g = F w_h - (g + t F[:, -1])
    fp.g.value = g + t * F[:, -1] if fp.shifted else g
    if fp.m is not None:
        fp.m.value = np.where(n.constant, 0.0, n.mu / n.s)
    P_n, q_n, c_n = _solve(fp, solver)
    if fp.shifted:
        c_n -= t
    return P_n, q_n, c_n


def _projected(n: _Normalised, P_n: np.ndarray, q_n: np.ndarray, c_n: float, structure: str,
               lower_bound: str) -> tuple[np.ndarray, np.ndarray, float]:
    """The solver meets the cone only to its tolerance: ``P_n, q_n, c_n`` projected onto it
    exactly (``P_n``'s cone, or the homogenised matrix's for ``lower_bound`` "zero"); then the
    coefficients of a constant column are zero (deleting a row and column of a PSD matrix keeps
    it PSD)."""
    if lower_bound == "zero":
        P_n, q_n, c_n = _nonnegative(P_n, q_n, c_n, n.y_mean / n.y_scale, structure)
    elif structure == "diagonal":
        P_n = np.diag(np.maximum(np.diag(P_n), 0.0))
    else:
        w_eig, V_eig = np.linalg.eigh(0.5 * (P_n + P_n.T))
        P_n = (V_eig * np.maximum(w_eig, 0.0)) @ V_eig.T
    P_n[n.constant, :] = 0.0
    P_n[:, n.constant] = 0.0
    q_n = np.where(n.constant, 0.0, q_n)
    return P_n, q_n, c_n


def _to_raw(n: _Normalised, P_n: np.ndarray, q_n: np.ndarray, c_n: float, anchor: tuple[int, ...],
            lower_bound: str) -> QuadraticValueFunction:
    """Step 4 of :func:`fit_quadratic`: the fit in raw coordinates (exact), the anchored ``q[i]``
    set to 0."""
    mu, y_scale = n.mu, n.y_scale
    d = 1.0 / n.s
    P = y_scale * (d[:, None] * P_n * d[None, :])
    P = 0.5 * (P + P.T)
    q = y_scale * d * q_n - 2.0 * P @ mu
    c = float(mu @ P @ mu - y_scale * (q_n * d) @ mu + y_scale * c_n + n.y_mean)
    q[list(anchor)] = 0.0
    if anchor and lower_bound == "zero":
        P, c = _raised_to_nonnegative(P, q, c)
    return QuadraticValueFunction(P=P, q=q, c=c)


# --------------------------------------------------------------------------------------------
# Fitted value iteration on a growing buffer
# --------------------------------------------------------------------------------------------


class ValueFunctionLearner:
    """Fitted value iteration on a growing transition buffer.

    Used by the fixed-horizon data collection and by the RL training (docs/design.md §3): closed-loop
    transitions are appended with :meth:`add`; every ``cfg.refit_every`` transitions (counted over
    the whole buffer, i.e. when ``len(self)`` is a multiple of ``refit_every``, and only once
    ``len(self) >= cfg.min_samples``) :meth:`fit` runs ``cfg.iterations`` sweeps of
    "n-step targets with the current fit, then refit". :meth:`fit` may also be called directly
    (e.g. for the final fit after data collection), whatever the buffer size.

    ``cfg.structure`` and ``cfg.lower_bound`` constrain the fit, ``cfg.polyak`` smooths the refits
    (:func:`polyak_average`; the first fit, from the zero function, is always taken whole) and
    ``cfg.violation == "penalty"`` puts each violating transition's ``terminal_value`` into the
    targets (:func:`n_step_targets`).

    Attributes:
        nz: dimension of ``z``.
        cfg: value-function settings.
        gamma: discount factor.
        vf: current fit; :meth:`QuadraticValueFunction.zero` until the first fit.
        n_fits: number of completed :meth:`fit` calls.
    """

    def __init__(self, nz: int, cfg: ValueFunctionConfig, gamma: float, anchor: Sequence[int] = ()) -> None:
        n_params(nz)  # validates nz
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        cfg.validate("value_function")
        self.nz = nz
        self.cfg = cfg
        self.gamma = float(gamma)
        self.anchor = tuple(anchor)  # feature indices fitted with q[i] = 0 (fit_quadratic)
        self.vf: QuadraticValueFunction = QuadraticValueFunction.zero(nz)
        self.n_fits = 0
        self._z: list[np.ndarray] = []
        self._l: list[float] = []
        self._z_next: list[np.ndarray] = []
        self._terminated: list[bool] = []
        self._episode_end: list[bool] = []
        self._terminal_value: list[float] = []
        self._arrays = {"z": np.zeros((0, nz)), "l": np.zeros(0), "z_next": np.zeros((0, nz)),
                        "terminated": np.zeros(0, dtype=bool), "episode_end": np.zeros(0, dtype=bool),
                        "terminal_value": np.zeros(0)}  # the first transitions as arrays (arrays())

    @classmethod
    def for_model(cls, model: Any, cfg: Config) -> ValueFunctionLearner:
        """The learner of a system model's value function (:class:`ahmpc.systems.base.SystemModel`:
        its ``nz`` and ``vf_anchor``) with ``cfg.value_function`` and the MPC's ``cfg.mpc.gamma``."""
        return cls(model.nz, cfg.value_function, cfg.mpc.gamma, model.vf_anchor)

    def __len__(self) -> int:
        return len(self._l)

    def _as_z(self, z: np.ndarray, name: str) -> np.ndarray:
        z = np.array(z, dtype=np.float64).reshape(-1)
        if z.shape != (self.nz,):
            raise ValueError(f"{name} must have shape ({self.nz},), got {z.shape}")
        if not np.all(np.isfinite(z)):
            raise ValueError(f"{name} must be finite, got {z}")
        return z

    def add(self, z: np.ndarray, l: float, z_next: np.ndarray, terminated: bool, episode_end: bool,
            terminal_value: float = 0.0, refit: bool = True) -> bool:
        """Append one transition ``(z, l, z_next)``; refit when due. Returns True if it refit.

        ``terminated`` implies an episode end. A buffer whose last transition is not marked
        ``episode_end`` is treated as ending there (bootstrap), see :func:`n_step_targets`.
        ``terminal_value``: the constraint cost of a violating transition (used by
        ``violation: penalty`` only). ``refit=False`` only stores (an offline fit).
        """
        l = float(l)
        if not np.isfinite(l):
            raise ValueError(f"stage cost l must be finite, got {l}")
        terminal_value = float(terminal_value)
        if not np.isfinite(terminal_value):
            raise ValueError(f"terminal_value must be finite, got {terminal_value}")
        self._z.append(self._as_z(z, "z"))
        self._l.append(l)
        self._z_next.append(self._as_z(z_next, "z_next"))
        self._terminated.append(bool(terminated))
        self._episode_end.append(bool(episode_end) or bool(terminated))
        self._terminal_value.append(terminal_value)
        n = len(self)
        if refit and n >= self.cfg.min_samples and n % self.cfg.refit_every == 0:
            self.fit()
            return True
        return False

    def arrays(self) -> dict[str, np.ndarray]:
        """The buffer as arrays: ``z`` and ``z_next`` ``(T, nz)``, ``l`` and ``terminal_value``
        ``(T,)``, flags bool ``(T,)``. Only the transitions added since the last call are
        converted (the buffer only grows); the arrays returned are the caller's own."""
        T, done = len(self), len(self._arrays["l"])
        if done < T:
            new = {
                "z": np.array(self._z[done:], dtype=np.float64).reshape(T - done, self.nz),
                "l": np.array(self._l[done:], dtype=np.float64),
                "z_next": np.array(self._z_next[done:], dtype=np.float64).reshape(T - done, self.nz),
                "terminated": np.array(self._terminated[done:], dtype=bool),
                "episode_end": np.array(self._episode_end[done:], dtype=bool),
                "terminal_value": np.array(self._terminal_value[done:], dtype=np.float64),
            }
            self._arrays = {k: np.concatenate([self._arrays[k], v]) for k, v in new.items()}
        return {k: v.copy() for k, v in self._arrays.items()}

    def extend(self, arrays: dict[str, np.ndarray]) -> None:
        """Append stored transitions (the layout of :meth:`arrays`; ``terminal_value`` optional)
        without refitting."""
        T = len(arrays["l"])
        tv = arrays.get("terminal_value", np.zeros(T))
        for i in range(T):
            self.add(arrays["z"][i], arrays["l"][i], arrays["z_next"][i], arrays["terminated"][i],
                     arrays["episode_end"][i], tv[i], refit=False)

    @TALLY.timed("refits")
    def fit(self) -> QuadraticValueFunction:
        """Run ``cfg.iterations`` fitted-value-iteration sweeps on the whole buffer.

        Each sweep computes n-step targets with the current fit and replaces it by the PSD
        least-squares fit to them; the result is then blended into :attr:`vf` by
        :func:`polyak_average` with ``cfg.polyak`` (the first fit is taken whole). Returns the
        new :attr:`vf`.
        """
        if len(self) == 0:
            raise ValueError("cannot fit a value function on an empty buffer")
        data = self.arrays()
        cfg = self.cfg
        terminal_value = data["terminal_value"] if cfg.violation == "penalty" else None
        targets = NStepTargets(data["l"], data["z_next"], data["terminated"], data["episode_end"], self.gamma,
                               cfg.n_step, terminal_value)
        design = QuadraticDesign(data["z"], cfg.ridge, cfg.structure, self.anchor, cfg.lower_bound)
        vf = self.vf
        for _ in range(cfg.iterations):
            vf = design.fit(targets(vf), cfg.solver)
        self.vf = vf if self.n_fits == 0 else polyak_average(self.vf, vf, cfg.polyak)
        self.n_fits += 1
        return self.vf


def polyak_average(old: QuadraticValueFunction, new: QuadraticValueFunction, rate: float) -> QuadraticValueFunction:
    """``theta = rate * theta_new + (1 - rate) * theta_old``; ``rate = 1`` returns ``new`` itself.

    A convex combination of PSD matrices is PSD, so the average is a valid value function.
    """
    if not 0.0 < rate <= 1.0:
        raise ValueError(f"polyak rate must be in (0, 1], got {rate}")
    if old.nz != new.nz:
        raise ValueError(f"cannot average value functions of nz={old.nz} and nz={new.nz}")
    if rate == 1.0:
        return new
    return QuadraticValueFunction.from_theta(rate * new.theta + (1.0 - rate) * old.theta, new.nz)
