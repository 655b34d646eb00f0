"""Compiled NLP functions (``mpc.<system>.jit``): the same optimum as CasADi's VM in both
schemes (a library per horizon, or one per system from the per-stage functions), and a disk
cache that compiles each problem once. Faults of the cache: ``tests/test_compile_cache.py``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ahmpc.config import with_solver_options
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.mpc import make_mpc
from ahmpc.mpc.compiled import verified
from ahmpc.mpc.ocp import build_ocp
from ahmpc.mpc.stagewise import horizon_functions, stage_pieces

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def _jit_cfg(cfg, system: str):
    return with_solver_options(cfg, [system], jit=True, jit_scheme="horizon", fallback="ipopt")  # the fallback tested too


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_compiled_solver_matches_the_vm_and_is_cached(cfg, system, tmp_path, monkeypatch):
    monkeypatch.setenv("AHMPC_JIT_CACHE", str(tmp_path))
    N = 6
    vm, jit = make_mpc(cfg, system), make_mpc(_jit_cfg(cfg, system), system)
    env = make_horizon_env(cfg, system, mpc=vm)
    env.reset(seed=3)
    p = env.plant
    P_stage, u_prev = p.mpc_parameters(N), np.zeros(vm.model.nu)
    a, _ = vm.solve(N, p.x, u_prev, P_stage)
    b, _ = jit.solve(N, p.x, u_prev, P_stage)
    assert a.success and b.success
    assert b.cost == pytest.approx(a.cost, rel=1e-8, abs=1e-10)
    np.testing.assert_allclose(b.x_pred, a.x_pred, atol=1e-7)
    np.testing.assert_allclose(b.u_pred, a.u_pred, atol=1e-7)

    # the fallback solver (IPOPT) of a compiled MPC reaches the same optimum
    fb = jit.fallback_solver(jit.ocp(N))
    ocp = jit.ocp(N)
    theta = np.zeros(ocp.n_theta)
    sol = fb(x0=jit.initial_guess(ocp, p.x), p=ocp.pack_parameters(p.x, u_prev, P_stage, theta),
             lam_x0=np.zeros(ocp.nw), lam_g0=np.zeros(ocp.ng))
    assert fb.stats()["success"] and sol["f"] == pytest.approx(a.cost, rel=1e-5, abs=10 * jit.cfg.tol)

    # one library per solver of this horizon, both built at its first use, each with its checksum
    libraries = sorted(tmp_path.glob("*.so"))
    assert [lib.name.startswith(f"{system}_N{N}_ipopt_") for lib in libraries].count(True) == 1
    assert len(libraries) == 2 and jit.ocp(N).library in libraries
    assert all(verified(lib) for lib in libraries)
    mtimes = [lib.stat().st_mtime_ns for lib in libraries]
    again = make_mpc(_jit_cfg(cfg, system), system)  # a new process would do the same
    again.prepare([N])
    assert again.ocp(N).library == jit.ocp(N).library
    assert sorted(tmp_path.glob("*.so")) == libraries and [lib.stat().st_mtime_ns for lib in libraries] == mtimes


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
@pytest.mark.parametrize("N", [1, 2, 7])
def test_assembled_nlp_functions_are_casadis_own(cfg, system, N):
    """``jit_scheme: stages``: every function the solvers evaluate, assembled from the
    per-stage derivatives, has the value and the sparsity pattern of the function each solver
    derives itself from ``build_ocp``'s problem (objective, constraints, gradient, constraint
    Jacobian, Hessian of the Lagrangian with fatrop's and IPOPT's outputs), at random points
    with random multipliers. Here on CasADi's VM: nothing compiled."""
    import casadi as ca

    from ahmpc.mpc.ocp import solver_options

    mpc = make_mpc(cfg, system)
    weight = 0.3  # a non-zero input-change weight: the term that couples neighbouring stages in the Hessian
    ocp, nlp = build_ocp(mpc.model, N, mpc.gamma, weight)
    assembled = horizon_functions(ocp, stage_pieces(mpc.model, weight), mpc.gamma)
    rng = np.random.default_rng(N)
    for solver in ("fatrop", "ipopt"):
        own = ca.nlpsol("own", solver, nlp, solver_options(solver, mpc.cfg, ocp))
        for name in ("nlp_f", "nlp_g", "nlp_jac_g", "nlp_grad_f", "nlp_hess_l"):
            ref, new = own.get_function(name), assembled.get(f"{name}_{solver}", assembled.get(name))
            assert new.name_out() == ref.name_out(), (solver, name)
            for _ in range(2):
                args = [rng.normal(size=ref.sparsity_in(i).nnz()) for i in range(ref.n_in())]
                for i, (a, b) in enumerate(zip(ref.call(args), new.call(args))):
                    assert new.sparsity_out(i) == ref.sparsity_out(i), (solver, name, i)
                    a, b = np.asarray(a.nonzeros()), np.asarray(b.nonzeros())
                    np.testing.assert_allclose(b, a, rtol=1e-11, atol=1e-11 * max(1.0, np.abs(a).max()),
                                               err_msg=f"{solver} {name} output {i}")


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_stage_library_serves_every_horizon_and_both_solvers(cfg, system, tmp_path, monkeypatch):
    """``jit_scheme: stages``: one library per system (compiled in seconds), and the primary
    and the fallback solver of any horizon reach the VM's optimum with it."""
    monkeypatch.setenv("AHMPC_JIT_CACHE", str(tmp_path))
    vm = make_mpc(cfg, system)
    stages = make_mpc(with_solver_options(cfg, [system], jit=True, jit_scheme="stages", fallback="ipopt"), system)
    env = make_horizon_env(cfg, system, mpc=vm)
    env.reset(seed=3)
    p = env.plant
    u_prev = np.zeros(vm.model.nu)
    for N in (3, 9):
        P_stage = p.mpc_parameters(N)
        a, _ = vm.solve(N, p.x, u_prev, P_stage)
        b, _ = stages.solve(N, p.x, u_prev, P_stage)
        assert a.success and b.success and not b.fallback_used
        assert b.cost == pytest.approx(a.cost, rel=1e-8, abs=1e-10)
        np.testing.assert_allclose(b.u_pred, a.u_pred, atol=1e-7)
        ocp = stages.ocp(N)
        fb = stages.fallback_solver(ocp)
        sol = fb(x0=stages.initial_guess(ocp, p.x), p=ocp.pack_parameters(p.x, u_prev, P_stage, np.zeros(ocp.n_theta)),
                 lam_x0=np.zeros(ocp.nw), lam_g0=np.zeros(ocp.ng))
        assert fb.stats()["success"] and sol["f"] == pytest.approx(a.cost, rel=1e-5, abs=10 * stages.cfg.tol)
    libraries = list(tmp_path.glob("*.so"))
    assert len(libraries) == 1 and libraries[0].name.startswith(f"{system}_stages_") and verified(libraries[0])


_KEY_SCRIPT = """
from ahmpc.config import SYSTEMS, load_config, with_solver_options
from ahmpc.mpc import make_mpc
from ahmpc.mpc.compiled import verified
from ahmpc.mpc.compiled import cache_key
from ahmpc.mpc.ocp import build_ocp
from ahmpc.mpc.ocp import build_ocp, solver_options
m = make_mpc(with_solver_options(load_config({params!r}), SYSTEMS, jit=False), {system!r})
ocp, nlp = build_ocp(m.model, {N}, m.gamma, m.cfg.input_change_weight)
print(cache_key(nlp, m.cfg.solver, solver_options(m.cfg.solver, m.cfg, ocp)))
"""


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_cache_key_is_stable_across_processes_and_tells_problems_apart(cfg, system):
    """The key is what lets another process load a library: the same NLP gives the same key
    in a fresh interpreter; another horizon, discount, weight or solver gives another."""
    import subprocess
    import sys

    from ahmpc.mpc.compiled import cache_key
    from ahmpc.mpc.ocp import build_ocp, solver_options

    mpc = make_mpc(cfg, system)

    def key(N=7, gamma=mpc.gamma, weight=mpc.cfg.input_change_weight, solver=mpc.cfg.solver):
        ocp, nlp = build_ocp(mpc.model, N, gamma, weight)
        return cache_key(nlp, solver, solver_options(solver, mpc.cfg, ocp))

    fresh = subprocess.run([sys.executable, "-c", _KEY_SCRIPT.format(params=str(PARAMS), system=system, N=7)],
                           capture_output=True, text=True, check=True).stdout.strip()
    assert fresh == key()
    others = {key(N=8), key(gamma=0.9), key(weight=0.5), key(solver="ipopt")}
    assert key() not in others and len(others) == 4
