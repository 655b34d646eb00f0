"""Does a fixed horizon's value function change its closed loop? ``python -m ahmpc.tools.vf_effect``.

    python -m ahmpc.tools.vf_effect --system collision_avoidance --N 45 [--starts 1] [--out DIR]

Collects the horizon's data with its value function in the loop exactly as the stage
``collect_fixed_horizon`` does (replicate 0, ``collect.steps`` steps; CasADi's VM), prints
what the fit is (eigenvalues of ``P``, ``q``, ``c``, the spread of ``V`` over its own data),
then scores the horizon on the stored test set with and without it and prints the episode
totals side by side. Written for issue 11 ("N = 45's value function changes nothing").
``--starts 1`` reproduces the single-start MPC of the committed run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ahmpc.agents import FixedHorizon
from ahmpc.collect import collect_fixed_horizon
from ahmpc.config import SYSTEMS, load_config, with_solver_options
from ahmpc.evaluation.jobs import evaluate_job
from ahmpc.evaluation.records import Records
from ahmpc.evaluation.test_set import load_test_set


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m ahmpc.tools.vf_effect", description=__doc__.splitlines()[0])
    ap.add_argument("--system", choices=SYSTEMS, default="collision_avoidance")
    ap.add_argument("--N", type=int, default=45)
    ap.add_argument("--starts", type=int, default=None, help="mpc.<system>.starts (default: params.yaml)")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--out", default="vf_effect", help="folder for the fitted value function")
    args = ap.parse_args(argv)
    changes = {"jit": False} | ({"starts": args.starts} if args.starts is not None else {})
    cfg = with_solver_options(load_config(args.params), SYSTEMS, **changes)
    t0 = time.perf_counter()
    res = collect_fixed_horizon(cfg, args.system, args.N, progress=False)
    vf = res.value_function
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    vf.save(out / "value_function.json")
    z = res.transitions[[f"z{i}" for i in range(vf.nz)]].to_numpy()
    v = vf(z)
    print(f"collected {res.summary['steps']} steps in {time.perf_counter() - t0:.0f} s: "
          f"{res.summary['episodes_completed']} episodes, {res.summary['goals']} goals, {res.summary['violations']} violations")
    print("eigenvalues of P:", np.round(np.linalg.eigvalsh(np.asarray(vf.P)), 6).tolist())
    print("q:", np.round(np.asarray(vf.q), 4).tolist(), " c:", round(float(vf.c), 4))
    print(f"V over its own data: min {v.min():.3f}, median {np.median(v):.3f}, max {v.max():.3f}, std {v.std():.3f}")
    episodes = load_test_set(Records(".").test_set(args.system), args.system)
    totals = {}
    for use_vf in (True, False):
        _, eps = evaluate_job(cfg, args.system, FixedHorizon(args.N), str(out / "value_function.json"), use_vf,
                              episodes, {"policy": f"N={args.N}"}, None)
        totals[use_vf] = eps.total.to_numpy()
    print("test episode   with VF   without VF   difference")
    for i, (a, b) in enumerate(zip(totals[True], totals[False])):
        print(f"{i:12d} {a:9.3f} {b:12.3f} {a - b:12.4f}")
    print(f"mean         {totals[True].mean():9.3f} {totals[False].mean():12.3f}")


if __name__ == "__main__":
    main()
