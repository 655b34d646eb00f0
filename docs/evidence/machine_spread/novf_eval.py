"""python novf_eval.py ROOT SET N... : unicycle fixed horizons without value function on study6's stored validation episodes,
compared bit for bit with study6's records (scratch)."""
import sys
from pathlib import Path
import pandas as pd
from ahmpc.agents import FixedHorizon
from ahmpc.config import load_config
from ahmpc.evaluation.jobs import evaluate_job
from ahmpc.evaluation.records import fixed_labels
from ahmpc.stages.inputs import read_episode_set

root = Path(sys.argv.pop(1))  # a checkout whose reports/ hold the records to compare with (study6: fdf40c9)
cfg = load_config(root / "params.yaml")
system, eset = "collision_avoidance", sys.argv[1]
stored = pd.read_csv(root / f"reports/eval/{system}_fixed_episodes.csv")
stored = stored[(stored.set == eset) & ~stored.vf]
episodes = read_episode_set(cfg, root, system, eset)
same = diff = 0
for N in map(int, sys.argv[2:]):
    _, eps = evaluate_job(cfg, system, FixedHorizon(N), None, False, episodes, fixed_labels(N, -1, eset), None)
    s = stored[stored.N_fixed == N].set_index("episode").total
    e = eps.set_index("episode").total
    d = (s - e.reindex(s.index)).abs()
    same += int((d == 0).sum()); diff += int((d != 0).sum())
    print(f"N={N}: {int((d == 0).sum())} of {len(d)} totals bit-equal to study6, max abs diff {d.max():.3g}", flush=True)
print(f"all: {same} bit-equal, {diff} differ")
