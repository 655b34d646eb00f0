"""python one_collect.py PARAMS SYSTEM N REPLICATE: one collection job's summary with the code on PYTHONPATH (scratch)."""
import sys, json
from ahmpc.config import load_config
from ahmpc.collect import collect_fixed_horizon, replicate_config
cfg = load_config(sys.argv[1])
res = collect_fixed_horizon(replicate_config(cfg, int(sys.argv[4])), sys.argv[2], int(sys.argv[3]), progress=False)
s = {k: v for k, v in res.summary.items() if k not in ("wall_s", "median_solve_ms")}
print(json.dumps(s))
