"""Does CasADi's record_time cost solve time? Closed-loop episodes with record_time True, then False (a patched
solver_options), same seeds; run: PYTHONPATH=src python docs/evidence/record_time_cost.py SYSTEM N [N ...]"""
import sys, time
import numpy as np
import ahmpc.mpc.ocp as ocpmod
from ahmpc.config import load_config
from ahmpc.envs import make_horizon_env
from ahmpc.tools.bench import bench_seeds, run_episodes

orig = ocpmod.solver_options
def patched(flag):
    def so(name, cfg, ocp):
        o = orig(name, cfg, ocp); o["record_time"] = flag; return o
    return so

cfg = load_config("params.yaml")
system = sys.argv[1]; Ns = [int(a) for a in sys.argv[2:]]
res = {}
for flag in (True, False):
    ocpmod.solver_options = patched(flag)
    import ahmpc.mpc.controller as ctl
    if hasattr(ctl, "solver_options"): ctl.solver_options = ocpmod.solver_options
    env = make_horizon_env(cfg, system)
    for N in Ns: env.mpc.ocp(N)
    seeds, _ = bench_seeds(cfg.test.seed, system, 3)
    for N in Ns:
        t = time.process_time(); r = run_episodes(env, seeds, N); w = time.process_time() - t
        res[(flag, N)] = r
        print(system, "record_time", flag, "N", N, "median solve ms %.3f" % (1e3*np.median(r["times"])),
              "solver ms %.3f" % (1e3*np.median(r["solver_times"])), "episodes CPU %.2f s" % w, flush=True)
for N in Ns:
    a, b = res[(True, N)], res[(False, N)]
    print("N", N, "same iterations:", np.array_equal(a["iterations"], b["iterations"]), "same success:", np.array_equal(a["success"], b["success"]),
          "speedup median %.2fx" % (np.median(a["times"]) / np.median(b["times"])))
