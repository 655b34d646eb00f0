"""The OCP of paper eq. (1) for one horizon ``N``, built once as a CasADi ``nlpsol``.

Decision variables in stage-wise order (what fatrop needs):
``[x_0, u_0, x_1, u_1, s_1, ..., x_{N-1}, u_{N-1}, s_{N-1}, x_N, s_N]`` where ``s_k`` are
the soft-constraint slacks (absent when the system has none). Constraints, also
stage-wise: for ``k = 0..N`` the gap ``x_{k+1} - F(x_k, u_k) = 0`` (``k < N``) followed
by the path constraints of step ``k``: ``x_0 - xbar = 0`` at ``k = 0``, the hard obstacle
constraints and the softened ones (with their slacks ``s_k``) for ``k >= 1``.

NLP parameters: ``[xbar, u_prev, p_0..p_N, theta]`` with ``theta`` the flat weights of
the quadratic terminal cost ``V(z) = z'Pz + q'z + c``. Setting ``theta = 0`` removes
the value function; no solver is rebuilt when it changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ahmpc.config import SolverConfig
from ahmpc.systems.base import SystemModel
from ahmpc.value_function import n_params


@dataclass
class OCP:
    """One horizon's NLP, its solver(s) and the index maps used for warm starts."""

    N: int
    model: SystemModel
    nw: int
    ng: int
    n_theta: int
    idx_x: np.ndarray  # (N+1, nx) variable indices of x_k
    idx_u: np.ndarray  # (N, nu)
    idx_s: np.ndarray  # (N+1, n_soft); row 0 unused (-1)
    idx_gap: np.ndarray  # (N, nx) constraint rows of gap k (x_{k+1} - F(x_k, u_k))
    idx_init: np.ndarray  # (nx,) constraint rows of x_0 - xbar
    idx_path: np.ndarray  # (N+1, n_hard + n_soft); row 0 unused (-1)
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    solvers: dict = field(default_factory=dict)  # role -> BufferedSolver ("primary", "fallback")
    objective: ca.Function | None = None  # J(w, p), for cost checks
    nlp: dict | None = None  # symbolic problem, for solvers built later
    derived: dict = field(default_factory=dict, repr=False)  # arrays the controller derives once (warm-start maps)

    def pack_parameters(self, x0: np.ndarray, u_prev: np.ndarray, P_stage: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return np.concatenate([x0, u_prev, P_stage[: self.N + 1].ravel(), theta])


class _Stack:
    """The NLP's variables or constraints in the order they are added, with their bounds; each
    addition returns its index range."""

    def __init__(self) -> None:
        self.items: list[ca.SX] = []
        self.lb: list[np.ndarray] = []
        self.ub: list[np.ndarray] = []
        self.n = 0

    def add(self, expr: ca.SX, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        n = expr.shape[0]
        self.items.append(expr)
        self.lb.append(lb)
        self.ub.append(ub)
        idx = np.arange(self.n, self.n + n)
        self.n += n
        return idx

    def var(self, name: str, n: int, lb: np.ndarray, ub: np.ndarray) -> tuple[ca.SX, np.ndarray]:
        """A new symbol ``name`` of ``n`` variables."""
        v = ca.SX.sym(name, n)
        return v, self.add(v, lb, ub)


def build_ocp(model: SystemModel, N: int, gamma: float, input_change_weight: float) -> tuple[OCP, dict]:
    """Symbolic NLP of horizon ``N``; returns the index maps and the ``nlp`` dict."""
    if N < 1:
        raise ValueError(f"horizon N must be >= 1, got {N}")
    nx, nu, ns, nh, npk, nz = model.nx, model.nu, model.n_soft, model.n_hard, model.np_stage, model.nz
    F = model.discrete(1)
    xbar = ca.SX.sym("xbar", nx)
    u_prev = ca.SX.sym("u_prev", nu)
    Pk = ca.SX.sym("p", npk, N + 1)
    n_theta = n_params(nz)
    theta = ca.SX.sym("theta", n_theta)

    w, g = _Stack(), _Stack()  # variables, constraints
    idx_x = np.zeros((N + 1, nx), dtype=int)
    idx_u = np.zeros((N, nu), dtype=int)
    idx_s = -np.ones((N + 1, ns), dtype=int)
    idx_gap = np.zeros((N, nx), dtype=int)
    idx_path = -np.ones((N + 1, nh + ns), dtype=int)

    # Variables stage by stage: [x_k, u_k, s_k]; constraints stage by stage: the gap
    # x_{k+1} - F(x_k, u_k), then the path constraints of step k (the initial-state
    # equality at k = 0, obstacle constraints after). This is fatrop's stage-wise order.
    xs, us, ss = [], [], []
    inf = np.full(nx, np.inf)
    for k in range(N + 1):
        # x_0 is fixed by an equality constraint, so its bounds are left free (a measured
        # state on the boundary must not make the NLP infeasible).
        xk, idx_x[k] = w.var(f"x_{k}", nx, -inf if k == 0 else model.x_lb, inf if k == 0 else model.x_ub)
        xs.append(xk)
        if k < N:
            uk, idx_u[k] = w.var(f"u_{k}", nu, model.u_lb, model.u_ub)
            us.append(uk)
        if k and ns:
            sk, idx_s[k] = w.var(f"s_{k}", ns, np.zeros(ns), np.full(ns, np.inf))
            ss.append(sk)
        else:
            ss.append(None)

    J = 0
    u_last = u_prev
    for k in range(N + 1):
        x = xs[k]
        if k < N:
            u = us[k]
            du = u - u_last
            J += gamma**k * (model.stage_cost(x, u, Pk[:, k]) + input_change_weight * ca.dot(du, du))
            idx_gap[k] = g.add(xs[k + 1] - F(x, u), np.zeros(nx), np.zeros(nx))
            u_last = u
        if k == 0:
            idx_init = g.add(x - xbar, np.zeros(nx), np.zeros(nx))
            continue
        path = []
        if nh:
            path.append(model.hard(x, Pk[:, k]))
        if ns:
            path.append(model.soft(x, Pk[:, k]) + ss[k])
            J += gamma**k * model.slack_weight * ca.sum1(ss[k])
        if path:
            idx_path[k] = g.add(ca.vertcat(*path), np.zeros(nh + ns), np.full(nh + ns, np.inf))
    z = model.z(x, Pk[:, N])
    P = ca.reshape(theta[: nz * nz], nz, nz).T  # theta holds P row-major
    q = theta[nz * nz: nz * nz + nz]
    c = theta[-1]
    J += gamma**N * (ca.dot(z, ca.mtimes(P, z)) + ca.dot(q, z) + c)

    wv = ca.vertcat(*w.items)
    pv = ca.vertcat(xbar, u_prev, ca.vec(Pk), theta)
    nlp = {"x": wv, "p": pv, "f": J, "g": ca.vertcat(*g.items)}
    ocp = OCP(
        N=N, model=model, nw=w.n, ng=g.n, n_theta=n_theta,
        idx_x=idx_x, idx_u=idx_u, idx_s=idx_s, idx_gap=idx_gap, idx_init=idx_init, idx_path=idx_path,
        lbw=np.concatenate(w.lb), ubw=np.concatenate(w.ub),
        lbg=np.concatenate(g.lb), ubg=np.concatenate(g.ub),
    )
    ocp.objective = ca.Function(f"J_{N}", [wv, pv], [J])
    return ocp, nlp


def solver_options(name: str, cfg: SolverConfig, ocp: OCP) -> dict:
    """nlpsol options per solver, as measured fastest on this problem class (docs/design.md §2)."""
    common = {"print_time": False, "record_time": True, "error_on_fail": False}
    if name == "fatrop":
        equality = [bool(lo == hi) for lo, hi in zip(ocp.lbg, ocp.ubg)]
        return {**common, "structure_detection": "auto", "equality": equality, "expand": True,
                "fatrop": {"mu_init": 1e-3, "print_level": 0, "max_iter": cfg.max_iter, "tol": cfg.tol}}
    if name == "ipopt":
        return {**common, "expand": True,
                "ipopt": {"print_level": 0, "sb": "yes", "max_iter": cfg.max_iter, "tol": cfg.tol,
                          "warm_start_init_point": "yes", "mu_init": 1e-3, "max_wall_time": cfg.max_wall_time_s,
                          # measured on the unicycle at N=30: 9 instead of 16 iterations per warm solve
                          "mu_strategy": "adaptive",
                          "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
                          "linear_solver": "mumps"}}
    raise ValueError(f"unknown solver {name!r}")
