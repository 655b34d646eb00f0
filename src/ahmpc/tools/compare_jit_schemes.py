"""Solve time of the two compile schemes and the VM, interleaved on the same problems.

    python -m ahmpc.tools.compare_jit_schemes cart_pendulum 50 [steps]
    python -m ahmpc.tools.compare_jit_schemes closed-loop cart_pendulum 30 [seeds]

A closed-loop episode (seed 3) with the VM MPC gives the problems: state, last input,
stage parameters and the shifted warm start of each step. Each problem is then solved by
the primary solver of ``jit_scheme: horizon`` (one library per horizon), ``jit_scheme:
stages`` (one library per system) and the VM, one after the other, three rounds. Reported
per variant: median CPU time of the process (``time.process_time``: robust against other
processes on a loaded machine) and median wall time of the solve, the ratio to ``horizon``,
and the largest difference of the solution to ``horizon``'s. Libraries go to
``$AHMPC_JIT_CACHE`` (compiled on first use).

``closed-loop``: whole episodes (reset seeds ``0..seeds-1``, default 3) at the fixed horizon
with each compiled scheme; printed per episode: steps, the largest difference of the state
trajectories and both total costs (``cost_total`` summed, what the env's reward scales).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from ahmpc.agents import FixedHorizon
from ahmpc.config import load_config, with_solver_options
from ahmpc.envs import make_horizon_env
from ahmpc.evaluation import runner
from ahmpc.mpc import make_mpc
from ahmpc.mpc.controller import _shift_g, _shift_w


def main(system: str, N: int, steps: int = 30, rounds: int = 3) -> None:
    cfg = load_config("params.yaml")
    variants = {name: make_mpc(with_solver_options(cfg, [system], **opts), system) for name, opts in
                (("horizon", dict(jit=True, jit_scheme="horizon")), ("stages", dict(jit=True, jit_scheme="stages")),
                 ("vm", dict(jit=False)))}
    solvers = {name: mpc.ocp(N).solvers["primary"] for name, mpc in variants.items()}
    vm = variants["vm"]
    ocp = vm.ocp(N)
    env = make_horizon_env(cfg, system, mpc=vm)
    env.reset(seed=3)
    problems = []
    for _ in range(steps):
        p = env.plant
        params = ocp.pack_parameters(p.x.copy(), env.u_prev.copy(), p.mpc_parameters(N), np.zeros(ocp.n_theta))
        cold = vm.initial_guess(ocp, p.x)
        if env.warm is None:
            problems.append((cold, params, np.zeros(ocp.nw), np.zeros(ocp.ng)))
        else:
            w0 = _shift_w(env.warm.w, ocp, ocp, 1, cold)
            w0[ocp.idx_x[0]] = p.x
            problems.append((w0, params, _shift_w(env.warm.lam_x, ocp, ocp, 1, np.zeros(ocp.nw)),
                             _shift_g(env.warm.lam_g, ocp, ocp, 1)))
        *_, terminated, truncated, _ = env.step_horizon(N)
        if terminated or truncated:
            break
    cpu = {k: [] for k in solvers}
    wall = {k: [] for k in solvers}
    diff = {k: 0.0 for k in solvers}
    for r in range(rounds):
        for problem in problems:
            x = {}
            for name, solver in solvers.items():
                c, t = time.process_time(), time.perf_counter()
                x[name] = solver(*problem)["x"]
                wall[name].append(time.perf_counter() - t)
                cpu[name].append(time.process_time() - c)
            for name in solvers:
                diff[name] = max(diff[name], float(np.max(np.abs(x[name] - x["horizon"]))))
    print(f"{system} N={N}: {len(problems)} problems x {rounds} rounds; {os.popen('uptime').read().strip()}")
    for name in solvers:
        c, w = np.median(cpu[name]), np.median(wall[name])
        print(f"  {name:8s} cpu {1e3 * c:7.3f} ms ({c / np.median(cpu['horizon']):4.2f}x)  "
              f"wall {1e3 * w:7.3f} ms ({w / np.median(wall['horizon']):4.2f}x)  max|x - x_horizon| {diff[name]:.1e}")


def closed_loop(system: str, N: int, seeds: int = 3) -> None:
    cfg = load_config("params.yaml")
    for seed in range(seeds):
        runs = {}
        for scheme in ("horizon", "stages"):
            c = with_solver_options(cfg, [system], jit=True, jit_scheme=scheme)
            env = make_horizon_env(c, system, mpc=make_mpc(c, system))
            steps = list(runner.closed_loop(env, FixedHorizon(N), seeds=[seed]))
            runs[scheme] = (np.array(env.plant.trajectory), sum(s.info["cost_total"] for s in steps))
        (a, ca_), (b, cb) = runs["horizon"], runs["stages"]
        n = min(len(a), len(b))
        print(f"{system} N={N} seed {seed}: steps {len(a) - 1} / {len(b) - 1}, max|x_stages - x_horizon| "
              f"{np.max(np.abs(a[:n] - b[:n])):.1e}, total cost {ca_:.6f} / {cb:.6f}", flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "closed-loop":
        closed_loop(sys.argv[2], int(sys.argv[3]), *(int(a) for a in sys.argv[4:]))
    else:
        main(sys.argv[1], int(sys.argv[2]), *(int(a) for a in sys.argv[3:]))
