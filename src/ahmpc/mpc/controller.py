"""Variable-horizon NMPC: one cached NLP per horizon, warm starts, failures as values.

Multi-start: :mod:`ahmpc.mpc.multistart`. The solvers evaluate the NLP on CasADi's VM
(``jit: false``) or with the NLP functions of the system's compiled library
(:mod:`ahmpc.mpc.compiled`), assembled from the stage functions of :mod:`ahmpc.mpc.stagewise`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ahmpc.config import SolverConfig
from ahmpc.mpc import stagewise
from ahmpc.mpc.buffered import BufferedSolver
from ahmpc.mpc.compiled import functions_library, load_external
from ahmpc.mpc.multistart import extra_starts, stalled
from ahmpc.mpc.ocp import OCP, build_ocp, solver_options
from ahmpc.tally import TALLY
from ahmpc.systems.base import SystemModel


@dataclass
class SolveRecord:
    """Outcome of one MPC call; a failed solve is a record, never an exception.

    ``solve_time_s`` is the measured wall time of the whole call (all attempts, every start of a
    multi-start);
    ``solver_time_s`` the wall time of the solver evaluation of the attempt that was used
    (``BufferedSolver.stats()["t_wall_total"]``).
    """

    N: int
    u0: np.ndarray
    x_pred: np.ndarray  # (N+1, nx)
    u_pred: np.ndarray  # (N, nu)
    cost: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    solver_time_s: float
    solver: str
    fallback_used: bool
    plan_reused: bool
    starts_tried: int = 1  # initial guesses solved (multi-start: SolverConfig.starts), all in solve_time_s
    start: str = "warm"  # the guess the used solution came from: warm (or the first, cold solve), a system
    #                      guess (left, right), cold; "none" when every attempt failed


@dataclass
class _Candidate:
    """One solver run from one initial guess."""

    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    f: float
    success: bool
    status: str
    iterations: int
    solver_time: float
    solver: str = ""
    fallback_used: bool = False
    start: str = "warm"


def _solve_once(solver: BufferedSolver, w0: np.ndarray, p: np.ndarray, lam_x0: np.ndarray,
                lam_g0: np.ndarray, tally: tuple[str, int, str]) -> _Candidate:
    """One solver run; its wall and CPU time go to the process's tally (``tally``: solver kind,
    horizon, role: ``primary`` (counted as a successful or failed solve), ``fallback``, ``extra_starts``)."""
    t0, c0 = time.perf_counter(), time.process_time()
    sol = solver(x0=w0, p=p, lam_x0=lam_x0, lam_g0=lam_g0)
    stats = solver.stats()
    w = sol["x"]
    candidate = _Candidate(w, sol["lam_g"], sol["lam_x"], float(sol["f"]),
                           bool(stats.get("success", False)) and bool(np.all(np.isfinite(w))),
                           str(stats.get("return_status", stats.get("success"))), int(stats.get("iter_count", 0)),
                           float(stats["t_wall_total"]))
    kind, N, role = tally
    part = ("solver_ok" if candidate.success else "solver_failed") if role == "primary" else role
    TALLY.solver_run(kind, N, part, time.perf_counter() - t0, time.process_time() - c0)
    return candidate


@dataclass
class WarmStart:
    """Primal-dual solution of the last solve, kept by the caller (the MPC is stateless)."""

    N: int
    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray


def _shift_maps(o: OCP, n: OCP, shift: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(dst_w, src_w, dst_g, src_g)``: the entries of ``n``'s variables and constraints and the
    entries of ``o``'s they take when advanced ``shift`` steps (:func:`_shift_w`), built once per
    pair of horizons and shift (kept on ``n``)."""
    key = (o.N, o.nw, o.ng, shift)
    maps = n.derived.get(key)
    if maps is None:
        No, Nn = o.N, n.N
        kx = np.minimum(np.arange(Nn + 1) + shift, No)
        ku = np.minimum(np.arange(Nn) + shift, No - 1)
        dst_w, src_w = [n.idx_x.ravel(), n.idx_u.ravel()], [o.idx_x[kx].ravel(), o.idx_u[ku].ravel()]
        if n.idx_s.shape[1]:
            ks = np.minimum(np.arange(1, Nn + 1) + shift, No)
            dst_w.append(n.idx_s[1:].ravel())
            src_w.append(o.idx_s[ks].ravel())
        kg = np.minimum(np.arange(Nn) + shift, No - 1)
        dst_g, src_g = [n.idx_init, n.idx_gap.ravel()], [o.idx_init, o.idx_gap[kg].ravel()]
        if n.idx_path.shape[1]:
            kp = np.minimum(np.arange(1, Nn + 1) + shift, No)
            dst_g.append(n.idx_path[1:].ravel())
            src_g.append(o.idx_path[kp].ravel())
        maps = n.derived[key] = tuple(np.concatenate(m) for m in (dst_w, src_w, dst_g, src_g))
    return maps


def _shift_w(old: np.ndarray, o: OCP, n: OCP, shift: int, fill: np.ndarray) -> np.ndarray:
    """Map a variable-shaped vector of ``o`` onto ``n``, advanced ``shift`` steps in time.

    Stage ``k`` of the new problem takes stage ``k + shift`` of the old, the last stage
    repeated when the new horizon is longer (padding), dropped when shorter (truncation).
    """
    dst, src, _, _ = _shift_maps(o, n, shift)
    new = fill.copy()
    new[dst] = old[src]
    return new


def _shift_g(old: np.ndarray, o: OCP, n: OCP, shift: int) -> np.ndarray:
    """Same as :func:`_shift_w` for constraint-shaped vectors (multipliers)."""
    _, _, dst, src = _shift_maps(o, n, shift)
    new = np.zeros(n.ng)
    new[dst] = old[src]
    return new


def _warm_guess(old: OCP, ocp: OCP, warm: WarmStart, shift: int, x0: np.ndarray,
                cold: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The primal guess and multipliers of ``ocp`` from the previous solution ``warm`` (of
    ``old``), advanced ``shift`` steps; the first predicted state is the measured ``x0``."""
    w0 = _shift_w(warm.w, old, ocp, shift, cold)
    w0[ocp.idx_x[0]] = x0
    return w0, _shift_g(warm.lam_g, old, ocp, shift), _shift_w(warm.lam_x, old, ocp, shift, np.zeros(ocp.nw))


def _record(model: SystemModel, ocp: OCP, w: np.ndarray, cost: float, t_start: float, **fields: Any) -> SolveRecord:
    """The record of a solve whose variables are ``w``: the predicted trajectory, its first input
    clipped into the box, the time since ``t_start``."""
    x_pred = w[ocp.idx_x]
    u_pred = w[ocp.idx_u]
    u0 = np.clip(u_pred[0], model.u_lb, model.u_ub)
    return SolveRecord(N=ocp.N, u0=u0, x_pred=x_pred, u_pred=u_pred, cost=cost,
                       solve_time_s=time.perf_counter() - t_start, **fields)


def check_inputs(model: SystemModel, N: int, **inputs: np.ndarray | None) -> None:
    """Refuse (``ValueError`` naming the input and the entry) a non-finite or mis-shaped state,
    last input, stage parameter or value-function weight before the solver sees it: fatrop,
    given a NaN initial state, stays in its first iteration for ever (it has no time limit)."""
    shapes = {"x0": (model.nx,), "u_prev": (model.nu,)}
    for name, value in inputs.items():
        if value is None:
            continue
        a = np.asarray(value, dtype=float)
        if name in shapes and a.shape != shapes[name]:
            raise ValueError(f"{model.name} MPC, horizon {N}: {name} has shape {a.shape}, expected {shapes[name]}")
        if not np.all(np.isfinite(a)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
            raise ValueError(f"{model.name} MPC, horizon {N}: {name} holds a non-finite number "
                             f"({a[bad]} at index {bad}); refused before the solve")


class MPC:
    """NMPC of paper eq. (1) for horizons ``1..horizon_max``.

    The NLP of each horizon is built on first use and cached, so a short horizon really
    costs less. Value-function weights, initial state, last input and all stage
    parameters are NLP parameters.

    Args:
        model: the system (dynamics, costs, constraints).
        cfg: solver choice and options of this system.
        gamma: discount factor of the objective.
        horizon_max: largest admissible horizon ``N_max``.
    """

    def __init__(self, model: SystemModel, cfg: SolverConfig, gamma: float, horizon_max: int):
        self.model = model
        self.cfg = cfg
        self.gamma = gamma
        self.horizon_max = horizon_max
        self._ocps: dict[int, OCP] = {}
        self._stage_library: Path | None = None  # with jit: the system's library (every horizon)
        self._externals: dict[str, ca.Function] = {}  # its loaded functions, by symbol
        self.tally_kind = f"{model.name}/{cfg.solver}/{'jit' if cfg.jit else 'vm'}"  # ahmpc.tally

    # ------------------------------------------------------------------ building
    def ocp(self, N: int) -> OCP:
        """The (cached) NLP of horizon ``N`` with its primary solver."""
        if not isinstance(N, (int, np.integer)) or not 1 <= N <= self.horizon_max:
            raise ValueError(f"horizon N must be an integer in [1, {self.horizon_max}], got {N!r}")
        N = int(N)
        if N not in self._ocps:
            ocp, nlp = build_ocp(self.model, N, self.gamma, self.cfg.input_change_weight)
            ocp.nlp = nlp  # kept to build the fallback solver on its first use
            ocp.solvers["primary"] = self._buffered(self._nlpsol(ocp, self.cfg.solver, f"mpc_{N}", "primary"), ocp)
            self._ocps[N] = ocp
        return self._ocps[N]

    def prepare(self, horizons) -> None:
        """Build (or load) both solvers of every horizon in ``horizons`` now: what a stage
        calls at its start, so that no solver is built in the middle of an episode."""
        for N in horizons:
            self.fallback_solver(self.ocp(N))

    def check_libraries(self) -> None:
        """At construction (``make_mpc``), with ``jit``: load (or build) the system's library now,
        so that a missing compiler or a bad cache fails before any episode, not mid-episode."""
        if self.cfg.jit:
            self.stage_library()

    def _options(self, ocp: OCP, solver: str, role: str) -> dict:
        if role == "primary":
            return solver_options(solver, self.cfg, ocp)
        opts = solver_options(self.cfg.fallback, self.cfg, ocp)
        if self.cfg.fallback == "ipopt":
            # the retry starts cold and may take longer: a warm start is what just failed
            opts["ipopt"] = {**opts["ipopt"], "warm_start_init_point": "no", "mu_init": 0.1,
                             "max_iter": 3 * self.cfg.max_iter}
        return opts

    def _solvers(self) -> tuple[str, ...]:
        """The solvers that need NLP functions: the primary, then the fallback if it is another."""
        return (self.cfg.solver,) + ((self.cfg.fallback,) if self.cfg.fallback not in ("none", self.cfg.solver) else ())

    def stage_library(self) -> Path:
        """The system's library with the NLP functions of every horizon ``1..horizon_max`` and
        both solvers (built once, then verified)."""
        if self._stage_library is None:
            args = (self.model, self.cfg.input_change_weight, self.gamma, self.horizon_max, self._solvers())
            self._stage_library = functions_library(lambda: stagewise.library_functions(*args), self.model.name,
                                                    "stages", key_parts=stagewise.library_key(*args))
        return self._stage_library

    def _nlpsol(self, ocp: OCP, solver: str, name: str, role: str) -> ca.Function:
        """``build_ocp``'s problem as the oracle; with ``jit`` what the solver evaluates comes
        compiled from the system's library (``nlpsol``'s function cache)."""
        opts = self._options(ocp, solver, role)
        if not self.cfg.jit:
            return ca.nlpsol(name, solver, ocp.nlp, opts)
        library = self.stage_library()
        for symbol in stagewise.symbols(solver, ocp.N):
            if symbol not in self._externals:
                self._externals[symbol] = load_external(symbol, library, self.model.name)
        return ca.nlpsol(name, solver, ocp.nlp, {**opts, "cache": stagewise.solver_cache(self._externals, solver, ocp.N)})

    def fallback_solver(self, ocp: OCP) -> BufferedSolver | None:
        """The retry solver of ``ocp``, built on first use (most horizons never need it)."""
        if self.cfg.fallback == "none":
            return None
        if "fallback" not in ocp.solvers:
            solver = self._nlpsol(ocp, self.cfg.fallback, f"mpc_{ocp.N}_fallback", "fallback")
            ocp.solvers["fallback"] = self._buffered(solver, ocp)
        return ocp.solvers["fallback"]

    def _buffered(self, solver: ca.Function, ocp: OCP) -> BufferedSolver:
        # IPOPT stops at max_wall_time_s by itself (a failed solve); a solve still running at twice
        # that (fatrop has no time option) ends its process instead of hanging it
        return BufferedSolver(solver, ocp.lbw, ocp.ubw, ocp.lbg, ocp.ubg, hard_limit_s=2 * self.cfg.max_wall_time_s,
                              label=f"{self.model.name}'s {solver.name()}")

    def initial_guess(self, ocp: OCP, x0: np.ndarray) -> np.ndarray:
        """Cold start: every predicted state at ``x0``, inputs at 0 clipped into their box."""
        template = ocp.derived.get("cold")
        if template is None:  # the inputs' part, the same at every call
            template = ocp.derived["cold"] = np.zeros(ocp.nw)
            template[ocp.idx_u] = np.clip(0.0, self.model.u_lb, self.model.u_ub)
        w = template.copy()
        w[ocp.idx_x] = x0
        return w

    # ------------------------------------------------------------------- solving
    def solve(self, N: int, x0: np.ndarray, u_prev: np.ndarray, P_stage: np.ndarray, theta: np.ndarray | None = None,
              warm: WarmStart | None = None, shift: int = 1) -> tuple[SolveRecord, WarmStart]:
        """Solve the OCP of horizon ``N`` from ``x0``: the primary solver from the warm start, the
        fallback (cold multipliers) if it failed, the extra starts of a multi-start; if every
        attempt failed, the previous plan shifted one step (or the cold guess) is applied.

        Args:
            N: horizon.
            x0: measured state.
            u_prev: last applied input (for the input-change term).
            P_stage: stage parameters, shape ``(>= N+1, np_stage)``, row ``k`` for step ``k``.
            theta: terminal-cost weights (``None``: no value function).
            warm: previous solution (any horizon); shifted by ``shift`` steps.

        Returns:
            The solve record and the warm start for the next call.
        """
        ocp = self.ocp(N)  # built on first use, outside the measured time
        if P_stage.shape[0] < N + 1:
            raise ValueError(f"P_stage has {P_stage.shape[0]} rows, horizon {N} needs {N + 1}")
        check_inputs(self.model, N, x0=x0, u_prev=u_prev, P_stage=P_stage[: N + 1], theta=theta)
        TALLY.call(self.tally_kind, N)
        t_start = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        if theta is None:
            theta = np.zeros(ocp.n_theta)
        p = ocp.pack_parameters(x0, np.asarray(u_prev, dtype=float), P_stage, np.asarray(theta, dtype=float))
        cold = self.initial_guess(ocp, x0)
        if warm is not None:
            w0, lam_g0, lam_x0 = _warm_guess(self._ocps[warm.N], ocp, warm, shift, x0, cold)
        else:
            w0, lam_g0, lam_x0 = cold, np.zeros(ocp.ng), np.zeros(ocp.nw)

        attempts = [("primary", w0, lam_g0, lam_x0)]
        if self.cfg.fallback != "none":
            attempts.append(("fallback", w0, np.zeros(ocp.ng), np.zeros(ocp.nw)))
        status, iterations, solver_time = "not_solved", 0, 0.0
        best: _Candidate | None = None
        for role, w_init, lg, lx in attempts:
            if role == "primary":
                solver = ocp.solvers["primary"]
            else:
                t_build = time.perf_counter()
                solver = self.fallback_solver(ocp)
                t_start += time.perf_counter() - t_build  # a first-use build is not solve time
            candidate = _solve_once(solver, w_init, p, lx, lg, (self.tally_kind, N, role))
            status, iterations, solver_time = candidate.status, iterations + candidate.iterations, candidate.solver_time
            if candidate.success:
                best = candidate
                best.solver, best.fallback_used = (self.cfg.solver, False) if role == "primary" else (self.cfg.fallback, True)
                break
        starts_tried = 1
        if self.cfg.starts > 1 and (self.cfg.starts_mode == "always" or best is None or stalled(self.model, self.cfg, best.w, ocp)):
            for name, w_init in extra_starts(self.model, ocp, x0, P_stage, cold, warm is not None)[: self.cfg.starts - 1]:
                candidate = _solve_once(ocp.solvers["primary"], w_init, p, np.zeros(ocp.nw), np.zeros(ocp.ng),
                                        (self.tally_kind, N, "extra_starts"))
                starts_tried += 1
                iterations += candidate.iterations
                if candidate.success and (best is None or candidate.f < best.f):
                    candidate.start, candidate.solver, candidate.fallback_used = name, self.cfg.solver, False
                    best = candidate
            if best is not None:
                status, solver_time = best.status, best.solver_time
        common = dict(status=status, iterations=iterations, solver_time_s=solver_time, starts_tried=starts_tried)
        if best is not None:
            record = _record(self.model, ocp, best.w, best.f, t_start, success=True, solver=best.solver,
                             fallback_used=best.fallback_used, plan_reused=False, start=best.start, **common)
            return record, WarmStart(N, best.w, best.lam_g, best.lam_x)
        cost = float(ocp.objective(w0, p))
        record = _record(self.model, ocp, w0, cost, t_start, success=False, solver="none",
                         fallback_used=len(attempts) > 1, plan_reused=warm is not None, start="none", **common)
        return record, WarmStart(N, w0, lam_g0, lam_x0)

    def cost_of(self, N: int, w: np.ndarray, x0, u_prev, P_stage, theta=None) -> float:
        """Objective of a given variable vector (for checks)."""
        ocp = self.ocp(N)
        theta = np.zeros(ocp.n_theta) if theta is None else theta
        return float(ocp.objective(w, ocp.pack_parameters(np.asarray(x0, float), np.asarray(u_prev, float), P_stage, theta)))
