"""Variable-horizon NMPC: one cached NLP per horizon, warm starts, failures as values.

Multi-start (``SolverConfig.starts``, ``starts_mode``; docs/design_choices.md): after the
warm-started solve, the system's own guesses (``SystemModel.initial_guesses``) and a cold
start, at every step or only after a failed or stalled solve (:meth:`MPC.stalled`); the
successful solution with the lowest objective is used, and the record's time counts every start.

The solvers evaluate the NLP on CasADi's VM (``jit: false``) or from compiled libraries
(:mod:`ahmpc.mpc.compiled`): one per horizon and solver (``jit_scheme: horizon``) or one
per system built from the stage functions of :mod:`ahmpc.mpc.stagewise` (``stages``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ahmpc.config import SolverConfig
from ahmpc.mpc import compiled, stagewise
from ahmpc.mpc.buffered import BufferedSolver
from ahmpc.mpc.compiled import functions_library, load_external, nlp_library, nlpsol_from_library
from ahmpc.mpc.ocp import OCP, build_ocp, solver_options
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
                lam_g0: np.ndarray) -> _Candidate:
    sol = solver(x0=w0, p=p, lam_x0=lam_x0, lam_g0=lam_g0)
    stats = solver.stats()
    w = sol["x"]
    return _Candidate(w, sol["lam_g"], sol["lam_x"], float(sol["f"]),
                      bool(stats.get("success", False)) and bool(np.all(np.isfinite(w))),
                      str(stats.get("return_status", stats.get("success"))), int(stats.get("iter_count", 0)),
                      float(stats["t_wall_total"]))


@dataclass
class WarmStart:
    """Primal-dual solution of the last solve, kept by the caller (the MPC is stateless)."""

    N: int
    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray


def _shift_w(old: np.ndarray, o: OCP, n: OCP, shift: int, fill: np.ndarray) -> np.ndarray:
    """Map a variable-shaped vector of ``o`` onto ``n``, advanced ``shift`` steps in time.

    Stage ``k`` of the new problem takes stage ``k + shift`` of the old, the last stage
    repeated when the new horizon is longer (padding), dropped when shorter (truncation).
    """
    new = fill.copy()
    No, Nn = o.N, n.N
    kx = np.minimum(np.arange(Nn + 1) + shift, No)
    new[n.idx_x] = old[o.idx_x[kx]]
    ku = np.minimum(np.arange(Nn) + shift, No - 1)
    new[n.idx_u] = old[o.idx_u[ku]]
    if n.idx_s.shape[1]:
        ks = np.minimum(np.arange(1, Nn + 1) + shift, No)
        new[n.idx_s[1:]] = old[o.idx_s[ks]]
    return new


def _shift_g(old: np.ndarray, o: OCP, n: OCP, shift: int) -> np.ndarray:
    """Same as :func:`_shift_w` for constraint-shaped vectors (multipliers)."""
    new = np.zeros(n.ng)
    new[n.idx_init] = old[o.idx_init]
    kg = np.minimum(np.arange(n.N) + shift, o.N - 1)
    new[n.idx_gap] = old[o.idx_gap[kg]]
    if n.idx_path.shape[1]:
        kp = np.minimum(np.arange(1, n.N + 1) + shift, o.N)
        new[n.idx_path[1:]] = old[o.idx_path[kp]]
    return new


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
        self._stage_library: Path | None = None  # jit_scheme "stages": the system's library (every horizon)
        self._externals: dict[str, ca.Function] = {}  # its loaded functions, by symbol

    # ------------------------------------------------------------------ building
    def ocp(self, N: int) -> OCP:
        """The (cached) NLP of horizon ``N``.

        With ``jit`` the libraries of both solvers of ``N`` are built or verified here, so a
        missing compiler or a bad cache entry fails at the first use of ``N``, not at the
        first failed solve that needs the fallback.
        """
        if not isinstance(N, (int, np.integer)) or not 1 <= N <= self.horizon_max:
            raise ValueError(f"horizon N must be an integer in [1, {self.horizon_max}], got {N!r}")
        N = int(N)
        if N not in self._ocps:
            ocp, nlp = build_ocp(self.model, N, self.gamma, self.cfg.input_change_weight)
            ocp.nlp = nlp  # kept to build the fallback solver on its first use
            ocp.solvers["primary"] = self._buffered(self._nlpsol(ocp, self.cfg.solver, f"mpc_{N}", "primary"), ocp)
            if self.cfg.jit and self.cfg.jit_scheme == "horizon" and len(self._solvers()) > 1:
                self._library(ocp, self.cfg.fallback, self._fallback_options(ocp))
            self._ocps[N] = ocp
        return self._ocps[N]

    def prepare(self, horizons) -> None:
        """Build (or load) both solvers of every horizon in ``horizons`` now: what a stage
        calls at its start, so that no library is compiled, and no compile error raised,
        in the middle of an episode."""
        for N in horizons:
            self.fallback_solver(self.ocp(N))

    def check_libraries(self) -> None:
        """At construction (``make_mpc``): fail now, not mid-episode, if a library will be needed
        that cannot be built. Scheme ``stages``: loads (or builds) the system's library. Scheme
        ``horizon``: when the compiler is missing or the cache not writable, every library of
        both solvers of every horizon must be in the cache and verified (with a compiler each
        horizon's libraries are built at its first use, as before)."""
        if not self.cfg.jit:
            return
        if self.cfg.jit_scheme == "stages":
            self.stage_library()
            return
        if not compiled.cannot_build():
            return
        solvers = list(zip(self._solvers(), ("primary", "fallback")))
        for N in range(1, self.horizon_max + 1):
            ocp, nlp = build_ocp(self.model, N, self.gamma, self.cfg.input_change_weight)
            ocp.nlp = nlp
            for solver, role in solvers:
                self._library(ocp, solver, self._options(ocp, solver, role))  # verified, or a CompileError naming N and the reason

    def _options(self, ocp: OCP, solver: str, role: str) -> dict:
        return solver_options(solver, self.cfg, ocp) if role == "primary" else self._fallback_options(ocp)

    def _fallback_options(self, ocp: OCP) -> dict:
        opts = solver_options(self.cfg.fallback, self.cfg, ocp)
        if self.cfg.fallback == "ipopt":
            # the retry starts cold and may take longer: a warm start is what just failed
            opts["ipopt"] = {**opts["ipopt"], "warm_start_init_point": "no", "mu_init": 0.1,
                             "max_iter": 3 * self.cfg.max_iter}
        return opts

    def _library(self, ocp: OCP, solver: str, opts: dict) -> Path:
        """Scheme ``horizon``: the library of ``solver`` for ``ocp`` (built or verified)."""
        # the functions a solver generates differ between solvers (fatrop's gradient has
        # other outputs than IPOPT's), so each solver gets its own library
        return nlp_library(ocp.nlp, solver, opts, self.model.name, ocp.N)

    def _solvers(self) -> tuple[str, ...]:
        """The solvers that need NLP functions: the primary, then the fallback if it is another."""
        return (self.cfg.solver,) + ((self.cfg.fallback,) if self.cfg.fallback not in ("none", self.cfg.solver) else ())

    def stage_library(self) -> Path:
        """Scheme ``stages``: the system's library with the NLP functions of every horizon
        ``1..horizon_max`` and both solvers (built once, then verified)."""
        if self._stage_library is None:
            args = (self.model, self.cfg.input_change_weight, self.gamma, self.horizon_max, self._solvers())
            self._stage_library = functions_library(lambda: stagewise.library_functions(*args), self.model.name,
                                                    "stages", key_parts=stagewise.library_key(*args))
        return self._stage_library

    def _stage_cache(self, solver: str, N: int) -> dict[str, ca.Function]:
        library = self.stage_library()
        for symbol in stagewise.symbols(solver, N):
            if symbol not in self._externals:
                self._externals[symbol] = load_external(symbol, library, self.model.name)
        return stagewise.solver_cache(self._externals, solver, N)

    def _nlpsol(self, ocp: OCP, solver: str, name: str, role: str) -> ca.Function:
        opts = self._options(ocp, solver, role)
        if not self.cfg.jit:
            return ca.nlpsol(name, solver, ocp.nlp, opts)
        if self.cfg.jit_scheme == "horizon":
            if role == "primary" or solver != self.cfg.solver:
                library = self._library(ocp, solver, opts)
            else:  # a fallback of the same solver shares the primary's library (solver options aside, the same code)
                library = ocp.library
            if role == "primary":
                ocp.library = library
            return nlpsol_from_library(name, solver, library, opts)
        # build_ocp's problem as the oracle; what the solver evaluates comes compiled from the cache
        return ca.nlpsol(name, solver, ocp.nlp, {**opts, "cache": self._stage_cache(solver, ocp.N)})

    def fallback_solver(self, ocp: OCP) -> ca.Function | None:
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
        w = np.zeros(ocp.nw)
        w[ocp.idx_x] = x0
        u_mid = np.clip(0.0, self.model.u_lb, self.model.u_ub)
        w[ocp.idx_u] = u_mid
        return w

    # ------------------------------------------------------------------- solving
    def solve(
        self,
        N: int,
        x0: np.ndarray,
        u_prev: np.ndarray,
        P_stage: np.ndarray,
        theta: np.ndarray | None = None,
        warm: WarmStart | None = None,
        shift: int = 1,
    ) -> tuple[SolveRecord, WarmStart]:
        """Solve the OCP of horizon ``N`` from ``x0``.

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
        self.check_inputs(N, x0=x0, u_prev=u_prev, P_stage=P_stage[: N + 1], theta=theta)
        t_start = time.perf_counter()
        x0 = np.asarray(x0, dtype=float)
        if theta is None:
            theta = np.zeros(ocp.n_theta)
        p = ocp.pack_parameters(x0, np.asarray(u_prev, dtype=float), P_stage, np.asarray(theta, dtype=float))
        cold = self.initial_guess(ocp, x0)
        if warm is not None:
            w0 = _shift_w(warm.w, self._ocps[warm.N], ocp, shift, cold)
            w0[ocp.idx_x[0]] = x0
            lam_g0 = _shift_g(warm.lam_g, self._ocps[warm.N], ocp, shift)
            lam_x0 = _shift_w(warm.lam_x, self._ocps[warm.N], ocp, shift, np.zeros(ocp.nw))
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
            candidate = _solve_once(solver, w_init, p, lx, lg)
            status, iterations, solver_time = candidate.status, iterations + candidate.iterations, candidate.solver_time
            if candidate.success:
                best = candidate
                best.solver, best.fallback_used = (self.cfg.solver, False) if role == "primary" else (self.cfg.fallback, True)
                break
        starts_tried = 1
        if self.cfg.starts > 1 and (self.cfg.starts_mode == "always" or best is None or self.stalled(best.w, ocp)):
            for name, w_init in self.extra_starts(ocp, x0, P_stage, cold, warm is not None)[: self.cfg.starts - 1]:
                candidate = _solve_once(ocp.solvers["primary"], w_init, p, np.zeros(ocp.nw), np.zeros(ocp.ng))
                starts_tried += 1
                iterations += candidate.iterations
                if candidate.success and (best is None or candidate.f < best.f):
                    candidate.start, candidate.solver, candidate.fallback_used = name, self.cfg.solver, False
                    best = candidate
            if best is not None:
                status, solver_time = best.status, best.solver_time
        if best is not None:
            new_warm = WarmStart(N, best.w, best.lam_g, best.lam_x)
            record = self._record(ocp, best.w, best.f, True, status, iterations, t_start, solver_time,
                                  best.solver, best.fallback_used, False, starts_tried, best.start)
            return record, new_warm
        # Every attempt failed: apply the previous plan shifted one step (or the cold guess).
        w = w0
        new_warm = WarmStart(N, w, lam_g0, lam_x0)
        cost = float(ocp.objective(w, p))
        record = self._record(ocp, w, cost, False, status, iterations, t_start, solver_time, "none",
                              len(attempts) > 1, warm is not None, starts_tried, "none")
        return record, new_warm

    def check_inputs(self, N: int, **inputs: np.ndarray | None) -> None:
        """Refuse (``ValueError`` naming the input and the entry) a non-finite or mis-shaped state,
        last input, stage parameter or value-function weight before the solver sees it: fatrop,
        given a NaN initial state, stays in its first iteration for ever (it has no time limit)."""
        shapes = {"x0": (self.model.nx,), "u_prev": (self.model.nu,)}
        for name, value in inputs.items():
            if value is None:
                continue
            a = np.asarray(value, dtype=float)
            if name in shapes and a.shape != shapes[name]:
                raise ValueError(f"{self.model.name} MPC, horizon {N}: {name} has shape {a.shape}, expected {shapes[name]}")
            if not np.all(np.isfinite(a)):
                bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
                raise ValueError(f"{self.model.name} MPC, horizon {N}: {name} holds a non-finite number "
                                 f"({a[bad]} at index {bad}); refused before the solve")

    # ------------------------------------------------------------- multi-start
    def stalled(self, w: np.ndarray, ocp: OCP) -> bool:
        """The stall test of ``starts_mode: stall``: the solution's first input makes no progress,
        i.e. its components ``SystemModel.stall_inputs`` (all if empty; the unicycle: its speed)
        are within ``stall_tol`` of 0 relative to the larger magnitude of their bounds (the
        vehicle stands still in front of an obstacle, a local minimum the warm start keeps
        returning to)."""
        idx = list(self.model.stall_inputs) or list(range(self.model.nu))
        scale = np.maximum(np.abs(self.model.u_lb), np.abs(self.model.u_ub))[idx]
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
        return bool(np.all(np.abs(w[ocp.idx_u[0]][idx]) <= self.cfg.stall_tol * scale))

    def extra_starts(self, ocp: OCP, x0: np.ndarray, P_stage: np.ndarray, cold: np.ndarray,
                     warm_started: bool) -> list[tuple[str, np.ndarray]]:
        """The initial guesses tried after the warm start, in order: the system's own
        (``SystemModel.initial_guesses``, e.g. the unicycle's detours left and right of the
        blocking obstacle), then the cold start (left out when the first solve was cold)."""
        guesses = []
        if self.model.initial_guesses is not None:
            for name, X, U in self.model.initial_guesses(x0, P_stage, ocp.N):
                w = cold.copy()
                w[ocp.idx_x] = X
                w[ocp.idx_x[0]] = x0
                w[ocp.idx_u] = np.clip(U, self.model.u_lb, self.model.u_ub)
                guesses.append((name, w))
        if warm_started:
            guesses.append(("cold", cold))
        return guesses

    def _record(self, ocp: OCP, w: np.ndarray, cost: float, success: bool, status: str, iterations: int,
                t_start: float, solver_time: float, solver: str, fallback_used: bool, plan_reused: bool,
                starts_tried: int, start: str) -> SolveRecord:
        x_pred = w[ocp.idx_x]
        u_pred = w[ocp.idx_u]
        u0 = np.clip(u_pred[0], self.model.u_lb, self.model.u_ub)
        return SolveRecord(
            N=ocp.N, u0=u0, x_pred=x_pred, u_pred=u_pred, cost=cost, success=success, status=status,
            iterations=iterations, solve_time_s=time.perf_counter() - t_start, solver_time_s=solver_time,
            solver=solver, fallback_used=fallback_used, plan_reused=plan_reused,
            starts_tried=starts_tried, start=start,
        )

    def cost_of(self, N: int, w: np.ndarray, x0, u_prev, P_stage, theta=None) -> float:
        """Objective of a given variable vector (for checks)."""
        ocp = self.ocp(N)
        theta = np.zeros(ocp.n_theta) if theta is None else theta
        return float(ocp.objective(w, ocp.pack_parameters(np.asarray(x0, float), np.asarray(u_prev, float), P_stage, theta)))
