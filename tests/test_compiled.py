"""Compiled NLP functions (``mpc.<system>.jit``): the same optimum as CasADi's VM, and a
disk cache that compiles each problem once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ahmpc.config import with_solver_options
from ahmpc.envs import make_horizon_env
from ahmpc.mpc import make_mpc

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def _jit_cfg(cfg, system: str):
    return with_solver_options(cfg, [system], jit=True)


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
    for lib in tmp_path.glob("*_ipopt_*.so"):
        lib.unlink()  # count below only the primary solver's library

    libraries = sorted(tmp_path.glob("*.so"))
    assert len(libraries) == 1 and jit.ocp(N).library == libraries[0]
    mtime = libraries[0].stat().st_mtime_ns
    again = make_mpc(_jit_cfg(cfg, system), system)  # a new process would do the same
    assert again.ocp(N).library == libraries[0] and libraries[0].stat().st_mtime_ns == mtime
    assert len(list(tmp_path.glob("*.so"))) == 1  # loaded, not recompiled
    assert make_mpc(_jit_cfg(cfg, system), system).ocp(N + 1).library != libraries[0]  # another NLP, another key


_KEY_SCRIPT = """
from ahmpc.config import SYSTEMS, load_config, with_solver_options
from ahmpc.mpc import make_mpc
from ahmpc.mpc.compiled import cache_key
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
