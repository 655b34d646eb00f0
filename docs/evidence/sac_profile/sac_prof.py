"""One unicycle SAC run at the paper's settings with fewer steps (seed 0), for a profiler:
``python docs/evidence/sac_profile/sac_prof.py STEPS`` from the project root."""
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import ahmpc  # noqa: F401  (one thread per process)
from ahmpc.config import load_config
from ahmpc.stages.inputs import read_episode_set
from ahmpc.train import train_horizon_policy

cfg = load_config("params.yaml")
cfg = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, total_steps=int(sys.argv[1]), eval_every=2000))
episodes = read_episode_set(cfg, Path("."), "collision_avoidance", "test")
t = time.perf_counter()
summary = train_horizon_policy(cfg, "collision_avoidance", 0, episodes, Path(tempfile.mkdtemp()))
print("wall", time.perf_counter() - t, summary)
