"""The OCP of :mod:`ahmpc.mpc.ocp` assembled from per-stage functions: one compile serves every horizon.

``build_ocp`` writes the NLP of a horizon ``N`` as one SX expression, so compiling it
(``mpc.<system>.jit``) means one C library per horizon and solver. Here the same NLP is
built from two small functions of the system, the same for every ``N``:

* ``stage(x_k, u_k, s_k, u_{k-1}, p_k, x_{k+1}) -> (gap_k, path_k, cost_k)`` with the gap
  ``x_{k+1} - F(x_k, u_k)``, the path constraints of step ``k`` (hard, then soft plus slack)
  and the undiscounted stage cost (tracking, input change, slack penalty);
* ``terminal(x_N, s_N, p_N, theta) -> (path_N, cost_N)``: the last path constraints, the
  slack penalty and the quadratic value function ``V(z)``.

Both are compiled once per system together with their first and second derivatives
(``jac_<name>``, ``jac_jac_<name>``: CasADi differentiates a call of an external function
through the Jacobian functions it finds in the library), loaded with ``ca.external`` and
called by an MX graph of horizon ``N``: ``stage`` mapped over ``k = 0..N-1``
(``Function.map``), ``terminal`` once. The solvers (fatrop, IPOPT) derive their NLP functions
(gradient, constraint Jacobian, Hessian of the Lagrangian) from that graph by AD, so no
horizon needs a compiler. Variables, constraints, their order and bounds are those of
``build_ocp`` (its index maps are reused); ``tests/test_compiled.py`` checks objective and
constraints against it on random points.

Measured (``python -m ahmpc.tools.compare_jit_schemes``, CPU time per warm solve, interleaved with the
per-horizon library and the VM; ``docs/speed_notes.md``): compiles in about 5 s per system,
but solves take 1.4-2.5 times as long as with the per-horizon library, as long as on
CasADi's VM or longer: what the compiled stage functions save, the MX graph around them
(the map, the Jacobian-times-seed wrappers CasADi builds for the derivatives) spends again.
Closed-loop trajectories differ from the per-horizon library's at floating-point level
(1e-16 to 1e-11 on test episodes); a long cold solve can end in another local optimum.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ahmpc.mpc.ocp import OCP
from ahmpc.systems.base import SystemModel
from ahmpc.value_function import n_params


def stage_functions(model: SystemModel, input_change_weight: float) -> list[ca.Function]:
    """``[stage, terminal]`` of ``model`` (SX; names carry the system)."""
    nx, nu, ns, npk, nz = model.nx, model.nu, model.n_soft, model.np_stage, model.nz
    F = model.discrete(1)
    x, u, s = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("s", ns)
    u_last, p, x_next = ca.SX.sym("u_last", nu), ca.SX.sym("p", npk), ca.SX.sym("x_next", nx)

    def path_and_slack(x, p, s):
        path = []
        if model.n_hard:
            path.append(model.hard(x, p))
        if ns:
            path.append(model.soft(x, p) + s)
        return ca.vertcat(*path) if path else ca.SX(0, 1), model.slack_weight * ca.sum1(s) if ns else 0

    du = u - u_last
    path, slack = path_and_slack(x, p, s)
    cost = model.stage_cost(x, u, p) + input_change_weight * ca.dot(du, du) + slack
    # the parameters are not differentiated (is_diff_in): no solver needs derivatives w.r.t. them
    # and their Jacobian blocks made the unicycle's solves 1.3 times slower (parametric
    # sensitivities, lam_p, of this NLP are therefore zero)
    stage = ca.Function(f"stage_{model.name}", [x, u, s, u_last, p, x_next], [x_next - F(x, u), path, cost],
                        ["x", "u", "s", "u_last", "p", "x_next"], ["gap", "path", "cost"],
                        {"is_diff_in": [True, True, True, True, False, True]})

    theta = ca.SX.sym("theta", n_params(nz))
    z = model.z(x, p)
    P = ca.reshape(theta[: nz * nz], nz, nz).T  # theta holds P row-major (as in build_ocp)
    q = theta[nz * nz: nz * nz + nz]
    path, slack = path_and_slack(x, p, s)
    terminal = ca.Function(f"terminal_{model.name}", [x, s, p, theta],
                           [path, slack + ca.dot(z, ca.mtimes(P, z)) + ca.dot(q, z) + theta[-1]],
                           ["x", "s", "p", "theta"], ["path", "cost"], {"is_diff_in": [True, True, False, False]})
    return [stage, terminal]


def with_derivatives(functions: list[ca.Function]) -> list[ca.Function]:
    """Each function with the derivative functions CasADi looks up by name in its library.

    ``jac_f`` and ``jac_jac_f`` suffice for every first and second derivative CasADi needs
    (it forms directional derivatives from Jacobians when no ``fwd<n>_f`` / ``adj<n>_f`` is
    found); ``adj1_f`` (the gradient) and ``jac_adj1_f`` (stage Hessian blocks) make the
    gradient and the Hessian of the Lagrangian cheaper. Measured on both systems at N = 50
    against adding ``fwd<n>_f`` / ``fwd<n>_adj1_f`` (n = 1, 2, 4, 8 or 1..10): no faster
    within the noise of a loaded machine, and 5-15 times the compile time.
    """
    out = []
    for f in functions:
        jac, adj = f.jacobian(), f.reverse(1)
        out += [f, jac, jac.jacobian(), adj, adj.jacobian()]
    return out


def stagewise_nlp(ocp: OCP, stage: ca.Function, terminal: ca.Function, gamma: float) -> dict:
    """The MX ``nlp`` dict of ``ocp``'s horizon built from (external) ``stage``/``terminal``."""
    model, N = ocp.model, ocp.N
    nx, nu, ns, npk = model.nx, model.nu, model.n_soft, model.np_stage
    w = ca.MX.sym("w", ocp.nw)
    pv = ca.MX.sym("p", nx + nu + npk * (N + 1) + ocp.n_theta)
    X = ca.reshape(w[ocp.idx_x.ravel().tolist()], nx, N + 1)
    U = ca.reshape(w[ocp.idx_u.ravel().tolist()], nu, N)
    S = ca.horzcat(ca.MX(ns, 1), ca.reshape(w[ocp.idx_s[1:].ravel().tolist()], ns, N)) if ns else ca.MX(0, N + 1)
    xbar, u_prev = pv[:nx], pv[nx:nx + nu]
    Pk = ca.reshape(pv[nx + nu: nx + nu + npk * (N + 1)], npk, N + 1)
    theta = pv[nx + nu + npk * (N + 1):]
    U_last = ca.horzcat(u_prev, U[:, : N - 1])
    gap, path, cost = stage.map(N)(X[:, :N], U, S[:, :N], U_last, Pk[:, :N], X[:, 1:])
    path_N, cost_N = terminal(X[:, N], S[:, N], Pk[:, N], theta)
    J = ca.mtimes(cost, ca.DM(gamma ** np.arange(N))) + gamma**N * cost_N
    # stage-wise order of build_ocp: gap_0, x_0 - xbar, (gap_k, path_k) for k = 1..N-1, path_N
    g = ca.vertcat(gap[:, 0], X[:, 0] - xbar, ca.vec(ca.vertcat(gap[:, 1:], path[:, 1:])), path_N)
    return {"x": w, "p": pv, "f": J, "g": g}
