"""Compiled NLP functions (``mpc.<system>.jit``): one library per system from the per-stage
functions, the same optimum as CasADi's VM, and a disk cache that compiles each system once.
Faults of the cache: ``tests/test_compile_cache.py``."""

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


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
@pytest.mark.parametrize("N", [1, 2, 7])
def test_assembled_nlp_functions_are_casadis_own(cfg, system, N):
    """Every function the solvers evaluate, assembled from the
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
    """One library per system (compiled in seconds), and the primary and the fallback solver
    of any horizon reach the VM's optimum with it; another MPC of the system loads it from the
    cache (a new process would do the same)."""
    monkeypatch.setenv("AHMPC_JIT_CACHE", str(tmp_path))
    vm = make_mpc(cfg, system)
    jit = with_solver_options(cfg, [system], jit=True, fallback="ipopt")  # the fallback tested too
    stages = make_mpc(jit, system)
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
    mtime = libraries[0].stat().st_mtime_ns
    assert make_mpc(jit, system).stage_library() == libraries[0]
    assert list(tmp_path.glob("*.so")) == libraries and libraries[0].stat().st_mtime_ns == mtime


_KEY_SCRIPT = """
from ahmpc.config import SYSTEMS, load_config, with_solver_options
from ahmpc.mpc import make_mpc
from ahmpc.mpc.stagewise import library_key
m = make_mpc(with_solver_options(load_config({params!r}), SYSTEMS, jit=False), {system!r})
print(repr(library_key(m.model, m.cfg.input_change_weight, m.gamma, m.horizon_max, ("fatrop", "ipopt"))))
"""


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_library_key_is_stable_across_processes_and_tells_problems_apart(cfg, system):
    """The key is what lets another process load a library: the same system gives the same key
    in a fresh interpreter; another largest horizon, discount, weight or solver set gives another."""
    import subprocess
    import sys

    from ahmpc.mpc.compiled import _digest
    from ahmpc.mpc.stagewise import library_key

    mpc = make_mpc(cfg, system)

    def key(horizon_max=mpc.horizon_max, gamma=mpc.gamma, weight=mpc.cfg.input_change_weight,
            solvers=("fatrop", "ipopt")):
        return library_key(mpc.model, weight, gamma, horizon_max, solvers)

    fresh = subprocess.run([sys.executable, "-c", _KEY_SCRIPT.format(params=str(PARAMS), system=system)],
                           capture_output=True, text=True, check=True).stdout.strip()
    assert fresh == repr(key())
    others = {_digest(key(horizon_max=mpc.horizon_max - 1)), _digest(key(gamma=0.9)), _digest(key(weight=0.5)),
              _digest(key(solvers=("fatrop",)))}
    assert _digest(key()) not in others and len(others) == 4
