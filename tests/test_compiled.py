"""Compiled NLP functions (``mpc.<system>.jit``): the same optimum as CasADi's VM, and a
disk cache that compiles each problem once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ahmpc.config import load_config, with_solver_options
from ahmpc.envs import make_horizon_env, make_mpc

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def _jit_cfg(cfg, system: str):
    return with_solver_options(cfg, [system], jit=True)


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_compiled_solver_matches_the_vm_and_is_cached(system, tmp_path, monkeypatch):
    monkeypatch.setenv("AHMPC_JIT_CACHE", str(tmp_path))
    cfg = with_solver_options(load_config(PARAMS), [system], jit=False)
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
    for lib in tmp_path.glob("*_ipopt_*.so"):
        lib.unlink()  # count below only the primary solver's library

    libraries = sorted(tmp_path.glob("*.so"))
    assert len(libraries) == 1 and jit.ocp(N).library == libraries[0]
    mtime = libraries[0].stat().st_mtime_ns
    again = make_mpc(_jit_cfg(cfg, system), system)  # a new process would do the same
    assert again.ocp(N).library == libraries[0] and libraries[0].stat().st_mtime_ns == mtime
    assert len(list(tmp_path.glob("*.so"))) == 1  # loaded, not recompiled
    assert make_mpc(_jit_cfg(cfg, system), system).ocp(N + 1).library != libraries[0]  # another NLP, another key
