"""The NLP functions of :mod:`ahmpc.mpc.ocp` assembled from per-stage derivatives: one compile serves every horizon.

``build_ocp`` writes the NLP of a horizon ``N`` as one SX expression; compiling what the
solver derives from it would cost one C library per horizon and solver, 10-20 s of gcc each,
because the generated code grows with ``N``. Here the functions a solver
evaluates (objective, constraints, gradient, constraint Jacobian, Hessian of the Lagrangian)
are assembled from three small **pieces**, the same for every ``N``:

* ``first`` (``k = 0``): variables ``[x_0, u_0, x_1]``, parameters ``[p_0, u_prev]``; the gap
  ``x_1 - F(x_0, u_0)`` and the tracking and input-change cost (no slack, no path constraint
  at ``k = 0``: the initial state is fixed);
* ``middle`` (``k = 1..N-1``): variables ``[x_k, u_k, s_k, u_{k-1}, x_{k+1}]``; the gap, the
  path constraints of step ``k`` (hard, then soft plus slack) and the stage cost with the slack
  penalty;
* ``last`` (``k = N``): variables ``[x_N, s_N]``, parameters ``[p_N, theta]``; the last path
  constraints, the slack penalty and the quadratic value function ``V(z)``;

plus the linear ``x_0 - xbar``. Each piece has its own SX derivatives (gradient of the cost,
Jacobian of the constraints, lower triangle of the Hessian of ``sigma cost + lam' con``),
differentiated once, symbolically, on a handful of variables. A horizon's function calls them
(``Function.map`` over ``k = 1..N-1``) and scatters their nonzeros into the NLP's with one
constant sparse matrix (summing where stages share a variable: ``u_{k-1}`` in the input-change
term). No AD runs on the horizon's graph, so its generated code is a few loops and index
arrays, and :func:`library_functions` puts every horizon ``1..N_max`` and both solvers into
**one library per system**: ``make compile`` on an empty cache took 53 s for both systems on
this 2-core machine with a study beside it (27 s of CPU; ``docs/performance.md``), against 200
libraries of 10-20 s each.

The solvers load them through ``nlpsol``'s function cache (:func:`solver_cache`), with
``build_ocp``'s SX problem as the oracle for anything else. Same values as CasADi's own
derivatives of ``build_ocp`` to rounding and the same sparsity patterns (both triangles for
fatrop, the upper one for IPOPT): ``tests/test_compiled.py``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ahmpc.mpc.ocp import OCP, build_ocp
from ahmpc.systems.base import SystemModel
from ahmpc.value_function import n_params

SOLVERS = ("fatrop", "ipopt")  # whose NLP functions are assembled here
# the functions a solver evaluates, by nlpsol cache name; the ones that differ between solvers
# (outputs of the gradient; both triangles of the Hessian or the upper one) carry the solver
SHARED = ("nlp_f", "nlp_g", "nlp_jac_g")
PER_SOLVER = ("nlp_grad_f", "nlp_hess_l")


@dataclass(frozen=True)
class Piece:
    """A local part of the NLP: constraints ``con(v, par)`` (rows of ``g``) and a cost term
    ``cost(v, par)`` of the decision variables ``v`` it touches, with their derivatives in ``v``."""

    con: ca.Function  # (v, par) -> con
    cost: ca.Function  # (v, par) -> cost
    grad: ca.Function  # (v, par) -> d cost / d v (dense)
    jac: ca.Function  # (v, par) -> d con / d v (sparse)
    hess: ca.Function  # (v, par, lam, sigma) -> lower triangle of the Hessian of sigma cost + lam' con
    nv: int
    nc: int


def _piece(name: str, v: ca.SX, par: ca.SX, con: ca.SX, cost: ca.SX) -> Piece:
    lam, sigma = ca.SX.sym("lam", con.shape[0]), ca.SX.sym("sigma")
    hess = ca.tril(ca.hessian(sigma * cost + ca.dot(lam, con), v)[0])
    return Piece(con=ca.Function(f"{name}_con", [v, par], [con]), cost=ca.Function(f"{name}_cost", [v, par], [cost]),
                 grad=ca.Function(f"{name}_grad", [v, par], [ca.gradient(cost, v)]),
                 jac=ca.Function(f"{name}_jac", [v, par], [ca.jacobian(con, v)]),
                 hess=ca.Function(f"{name}_hess", [v, par, lam, sigma], [hess]), nv=v.shape[0], nc=con.shape[0])


def stage_pieces(model: SystemModel, input_change_weight: float) -> tuple[Piece, Piece, Piece]:
    """``(first, middle, last)`` of ``model`` (see the module docstring)."""
    nx, nu, ns, npk, nz = model.nx, model.nu, model.n_soft, model.np_stage, model.nz
    F = model.discrete(1)
    x, u, s = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("s", ns)
    u_last, p, x_next = ca.SX.sym("u_last", nu), ca.SX.sym("p", npk), ca.SX.sym("x_next", nx)
    theta = ca.SX.sym("theta", n_params(nz))
    path = ([model.hard(x, p)] if model.n_hard else []) + ([model.soft(x, p) + s] if ns else [])
    path = ca.vertcat(*path) if path else ca.SX(0, 1)
    slack = model.slack_weight * ca.sum1(s) if ns else 0
    du = u - u_last
    track = model.stage_cost(x, u, p) + input_change_weight * ca.dot(du, du)
    gap = x_next - F(x, u)
    z = model.z(x, p)
    P = ca.reshape(theta[: nz * nz], nz, nz).T  # theta holds P row-major (as in build_ocp)
    V = ca.dot(z, ca.mtimes(P, z)) + ca.dot(theta[nz * nz: nz * nz + nz], z) + theta[-1]
    first = _piece(f"first_{model.name}", ca.vertcat(x, u, x_next), ca.vertcat(p, u_last), gap, track)
    middle = _piece(f"middle_{model.name}", ca.vertcat(x, u, s, u_last, x_next), p, ca.vertcat(gap, path), track + slack)
    last = _piece(f"last_{model.name}", ca.vertcat(x, s), ca.vertcat(p, theta), path, slack + V)
    return first, middle, last


def _scatter(rows: np.ndarray, cols: np.ndarray, target: ca.Sparsity, weights: np.ndarray | None = None) -> ca.DM:
    """The constant ``M`` with ``M[nz index of (rows[i], cols[i]) in target, i] = weights[i]``
    (entries with a negative row or column dropped; repeated targets summed)."""
    keep = (rows >= 0) & (cols >= 0)
    where = {rc: i for i, rc in enumerate(zip(*target.get_triplet()))}
    idx = np.array([where[rc] for rc in zip(rows[keep].tolist(), cols[keep].tolist())], dtype=int)
    values = np.ones(rows.size) if weights is None else np.asarray(weights, dtype=float)
    M = sp.csc_matrix((values[keep], (idx, np.flatnonzero(keep))), shape=(target.nnz(), rows.size))
    M.sum_duplicates()
    return ca.DM(ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist()), M.data)


def horizon_functions(ocp: OCP, pieces: tuple[Piece, Piece, Piece], gamma: float) -> dict[str, ca.Function]:
    """The NLP functions of ``ocp``'s horizon by cache name (``nlp_grad_f_fatrop`` etc. where
    they differ between solvers), with the signatures and sparsity patterns the solvers derive
    themselves from ``build_ocp``'s problem.

    One function of about 90 lines on purpose: it builds one MX graph, and every part of it
    (the pieces' calls, the constraint order, the gradient, the Jacobian, both Hessian
    triangles) reads the same symbols and scatter lists; split, each part would take and return
    most of them. Its source is part of the library's cache key (:func:`library_key`)."""
    first, middle, last = pieces
    model, N, nw, ng = ocp.model, ocp.N, ocp.nw, ocp.ng
    nx, nu, npk = model.nx, model.nu, model.np_stage
    w, pv = ca.MX.sym("x", nw), ca.MX.sym("p", nx + nu + npk * (N + 1) + ocp.n_theta)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
    Pk = ca.reshape(pv[nx + nu: nx + nu + npk * (N + 1)], npk, N + 1)
    u_prev, theta = pv[nx: nx + nu], pv[nx + nu + npk * (N + 1):]
    K = np.arange(1, N)
    # (piece, calls, variable indices (nv x calls), constraint rows (nc x calls; -1: none), parameters, cost weights)
    uses = [(first, 1, np.concatenate([ocp.idx_x[0], ocp.idx_u[0], ocp.idx_x[1]])[:, None], ocp.idx_gap[0][:, None],
             ca.vertcat(Pk[:, 0], u_prev), np.ones(1)),
            (middle, N - 1, np.concatenate([ocp.idx_x[K].T, ocp.idx_u[K].T, ocp.idx_s[K].T, ocp.idx_u[K - 1].T,
                                            ocp.idx_x[K + 1].T]),
             np.concatenate([ocp.idx_gap[K].T, ocp.idx_path[K].T]), Pk[:, 1:N], gamma ** K.astype(float)),
            (last, 1, np.concatenate([ocp.idx_x[N], ocp.idx_s[N]])[:, None], ocp.idx_path[N][:, None],
             ca.vertcat(Pk[:, N], theta), np.full(1, gamma**N))]

    f = 0
    g_src, g_rows, grad_src, grad_rows, grad_w = [], [], [], [], []
    jac_src, jac_r, jac_c, hess_src, hess_r, hess_c = [], [], [], [], [], []
    lam_padded = ca.vertcat(lam_g, 0)  # index ng: the multiplier of a row that is not a constraint
    for piece, calls, vidx, crow, par, weight in uses:
        if calls == 0:  # N = 1 has no middle stage
            continue

        def call(fun: ca.Function, *args):
            return fun(*args) if calls == 1 else fun.map(calls)(*args)

        v = ca.reshape(w[vidx.ravel(order="F").tolist()], piece.nv, calls)
        f += ca.mtimes(call(piece.cost, v, par), ca.DM(weight))
        g_src.append(ca.vec(call(piece.con, v, par)))
        g_rows.append(crow.ravel(order="F"))
        grad_src.append(ca.vec(call(piece.grad, v, par)))
        grad_rows.append(vidx.ravel(order="F"))
        grad_w.append(np.repeat(weight, piece.nv))
        jr, jc = (np.asarray(a, dtype=int) for a in piece.jac.sparsity_out(0).get_triplet())
        jac_src.append(call(piece.jac, v, par).nz[:])  # the calls' blocks side by side: nonzeros block after block
        jac_r.append(crow[jr].ravel(order="F"))
        jac_c.append(vidx[jc].ravel(order="F"))
        lam = ca.reshape(lam_padded[np.where(crow >= 0, crow, ng).ravel(order="F").tolist()], piece.nc, calls)
        hr, hc = (np.asarray(a, dtype=int) for a in piece.hess.sparsity_out(0).get_triplet())
        hess_src.append(call(piece.hess, v, par, lam, lam_f * ca.DM(weight).T).nz[:])
        hess_r.append(vidx[hr].ravel(order="F"))
        hess_c.append(vidx[hc].ravel(order="F"))
    g_src.append(w[ocp.idx_x[0].tolist()] - pv[:nx])  # x_0 - xbar
    g_rows.append(ocp.idx_init)
    jac_src.append(ca.DM.ones(nx))
    jac_r.append(ocp.idx_init)
    jac_c.append(ocp.idx_x[0])

    rows = np.concatenate(g_rows)
    order = np.full(ng, -1)
    order[rows[rows >= 0]] = np.flatnonzero(rows >= 0)
    assert (order >= 0).all(), "a constraint row of the NLP is not produced by any piece"
    g = ca.vertcat(*g_src)[order.tolist()]
    gr = np.concatenate(grad_rows)
    grad_f = ca.mtimes(_scatter(gr, np.zeros_like(gr), ca.Sparsity.dense(nw, 1), np.concatenate(grad_w)),
                       ca.vertcat(*grad_src))
    jr, jc = np.concatenate(jac_r), np.concatenate(jac_c)
    keep = (jr >= 0) & (jc >= 0)
    jac_sp = ca.Sparsity.triplet(ng, nw, jr[keep].tolist(), jc[keep].tolist())
    jac = ca.MX(jac_sp, ca.mtimes(_scatter(jr, jc, jac_sp), ca.vertcat(*jac_src)))
    hr, hc = np.concatenate(hess_r), np.concatenate(hess_c)
    h_src = ca.vertcat(*hess_src)
    ok = (hr >= 0) & (hc >= 0)  # entries of a parameter (u_prev) or of an absent slack (s_0) dropped
    lo, hi = np.where(ok, np.minimum(hr, hc), -1), np.where(ok, np.maximum(hr, hc), -1)
    triu = ca.Sparsity.triplet(nw, nw, lo[ok].tolist(), hi[ok].tolist())  # IPOPT: the upper triangle
    hess_triu = ca.MX(triu, ca.mtimes(_scatter(lo, hi, triu), h_src))
    mirror = ok & (lo != hi)  # fatrop: both triangles
    fr, fc = np.concatenate([lo, np.where(mirror, hi, -1)]), np.concatenate([hi, np.where(mirror, lo, -1)])
    kf = (fr >= 0) & (fc >= 0)
    both = ca.Sparsity.triplet(nw, nw, fr[kf].tolist(), fc[kf].tolist())
    hess_both = ca.MX(both, ca.mtimes(_scatter(fr, fc, both), ca.vertcat(h_src, h_src)))
    xp, xpl = ["x", "p"], ["x", "p", "lam_f", "lam_g"]
    return {
        "nlp_f": ca.Function("nlp_f", [w, pv], [f], xp, ["f"]),
        "nlp_g": ca.Function("nlp_g", [w, pv], [g], xp, ["g"]),
        "nlp_jac_g": ca.Function("nlp_jac_g", [w, pv], [g, jac], xp, ["g", "jac_g_x"]),
        "nlp_grad_f_fatrop": ca.Function("nlp_grad_f", [w, pv], [grad_f], xp, ["grad_f_x"]),
        "nlp_grad_f_ipopt": ca.Function("nlp_grad_f", [w, pv], [f, grad_f], xp, ["f", "grad_f_x"]),
        "nlp_hess_l_fatrop": ca.Function("nlp_hess_l", [w, pv, lam_f, lam_g],
                                         [lam_f * grad_f + ca.mtimes(jac.T, lam_g), hess_both], xpl,
                                         ["grad_gamma_x", "hess_gamma_x_x"]),
        "nlp_hess_l_ipopt": ca.Function("nlp_hess_l", [w, pv, lam_f, lam_g], [hess_triu], xpl, ["triu_hess_gamma_x_x"]),
    }


def _symbol(name: str, solver: str, N: int) -> str:
    return f"{name}_{solver}_N{N}" if name in PER_SOLVER else f"{name}_N{N}"


def library_key(model: SystemModel, input_change_weight: float, gamma: float, horizon_max: int,
                solvers: tuple[str, ...]) -> list[str]:
    """What determines :func:`library_functions`' code, cheap to compute (nothing of a horizon
    is built): the pieces, the discount, the horizons, the solvers and this module's source."""
    pieces = stage_pieces(model, input_change_weight)
    source = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()
    return [*(f.serialize() for p in pieces for f in (p.con, p.cost, p.grad, p.jac, p.hess)),
            repr((float(gamma), int(horizon_max), tuple(solvers))), source]


def library_functions(model: SystemModel, input_change_weight: float, gamma: float, horizon_max: int,
                      solvers: tuple[str, ...]) -> list[ca.Function]:
    """Every horizon's NLP functions for ``solvers``, named ``<cache name>[_<solver>]_N<N>``
    (one library; the pieces are generated once, shared by all)."""
    unknown = set(solvers) - set(SOLVERS)
    if unknown:
        raise ValueError(f"the stage library assembles the NLP functions of {', '.join(SOLVERS)}, not {sorted(unknown)}")
    pieces = stage_pieces(model, input_change_weight)
    keys = [*SHARED, *(f"{name}_{s}" for name in PER_SOLVER for s in solvers)]  # of horizon_functions
    out = []
    for N in range(1, horizon_max + 1):
        functions = horizon_functions(build_ocp(model, N, gamma, input_change_weight)[0], pieces, gamma)
        out += [_renamed(functions[key], f"{key}_N{N}") for key in keys]  # = _symbol(name, solver, N)
    return out


def _renamed(f: ca.Function, name: str) -> ca.Function:
    """``f`` under another name: an MX function with one call of ``f``."""
    args = f.mx_in()
    return ca.Function(name, args, f.call(args), f.name_in(), f.name_out())


def solver_cache(externals: dict[str, ca.Function], solver: str, N: int) -> dict[str, ca.Function]:
    """``nlpsol``'s ``cache`` option for ``solver`` at horizon ``N``: each loaded function under
    the name the solver asks for (the cache matches by name; the wrapper is one call)."""
    return {name: _renamed(externals[_symbol(name, solver, N)], name) for name in (*SHARED, *PER_SOLVER)}


def symbols(solver: str, N: int) -> list[str]:
    """The library's function names that :func:`solver_cache` needs for ``solver`` at ``N``."""
    return [_symbol(name, solver, N) for name in (*SHARED, *PER_SOLVER)]
