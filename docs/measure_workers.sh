#!/usr/bin/env bash
# Stage time against workers (docs/cluster.md): one small stage of a finished quick profile,
# run with 1 and 2 process workers and on a local Ray instance, twice each, one after another.
# usage: bash docs/measure_workers.sh QUICK_DIR   (QUICK_DIR: the folder `make quick` ran in)
set -euo pipefail
quick=$(cd "$1" && pwd)
project=$(cd "$(dirname "$0")/.." && pwd)
py=${PY:-$project/.venv/bin/python}
work=$(mktemp -d)
cp -r "$quick/data" "$quick/params.yaml" "$work/"
cd "$work"
"$py" - <<'PY'
import yaml
raw = yaml.safe_load(open("params.yaml"))
for name, workers, backend in (("process_1", 1, "process"), ("process_2", 2, "process"), ("ray_2", 2, "ray")):
    raw["collect"]["workers"], raw["workers"]["backend"] = workers, backend
    yaml.safe_dump(raw, open(f"p_{name}.yaml", "w"), sort_keys=False)
PY
uptime
for round in 1 2; do
  for p in p_process_1 p_process_2 p_ray_2; do
    s=$(date +%s.%N)
    "$py" -m ahmpc.stages.evaluate_fixed_horizons --system collision_avoidance --params $p.yaml --root . > log_$p.txt 2>&1
    e=$(date +%s.%N)
    stage=$("$py" -c "import json; print(round(json.load(open('reports/timings/evaluate_fixed_horizons_collision_avoidance.json'))['wall_s'], 1))")
    echo "$p round=$round wall_s=$(echo "$e - $s" | bc) stage_s=$stage load=$(cut -d' ' -f1 /proc/loadavg)"
  done
done
rm -rf "$work"
