"""Where does a fixed horizon's value function have its minimum, and does that decide the closed loop?

    python -m ahmpc.tools.vf_minimum [--root .] [--system collision_avoidance] [--N 5]
                                      [--set validation] [--zero 0 1] [--out FILE]

For every collection replicate of the stage ``collect_fixed_horizon`` (``data/fixed/``, so
run after the study), prints the minimiser ``z* = argmin z'Pz + q'z + c`` of the stored
value function, then scores the horizon on a stored episode set twice: with the value
function as fitted, and with the linear coefficients ``q[i]`` of the features ``--zero`` set
to 0 (``P`` and ``c`` unchanged: for a diagonal ``P`` this moves the minimum in those features
to 0 and leaves the rest). With the unicycle's ``reference`` features
``z = [px - tx, py - ty, theta, gx - tx, gy - ty]`` the default ``--zero 0 1`` puts the
minimum in position at the reference point. Written for issue 11 (N = 5 with a value function
reaches the goal with one collection seed and parks short of it with the others); the result
is in ``docs/vf_design_notes.md`` ("Why N = 5 is a lottery"). A diagnostic, not a design
option: it edits a fitted value function instead of fitting under a constraint.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from ahmpc.config import EPISODE_SETS, SYSTEMS, load_config
from ahmpc.value_function import QuadraticValueFunction

FLAT = 1e-9  # relative curvature below which a direction of P counts as flat


def minimiser(vf: QuadraticValueFunction) -> np.ndarray:
    """``argmin_z z'Pz + q'z`` (``2 P z = -q``); for a singular ``P`` the least-norm solution
    of the least-squares system: a direction whose curvature is below ``FLAT`` times the
    largest gets 0 (there ``V`` is linear, with no minimum)."""
    return np.linalg.lstsq(2.0 * vf.P, -vf.q, rcond=FLAT)[0]


def with_zero_linear(vf: QuadraticValueFunction, features: list[int]) -> QuadraticValueFunction:
    """The same value function with ``q[i] = 0`` for every ``i`` in ``features``."""
    bad = [i for i in features if not 0 <= i < vf.nz]
    if bad:
        raise ValueError(f"--zero: feature indices {bad} outside 0..{vf.nz - 1}")
    q = vf.q.copy()
    q[features] = 0.0
    return QuadraticValueFunction(P=vf.P.copy(), q=q, c=vf.c)


def main(argv: list[str] | None = None) -> None:
    from ahmpc.agents import FixedHorizon
    from ahmpc.errors import UserError
    from ahmpc.evaluation.jobs import evaluate_job
    from ahmpc.evaluation.records import Records
    from ahmpc.stages.inputs import read_episode_set

    ap = argparse.ArgumentParser(prog="python -m ahmpc.tools.vf_minimum", description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path("."), help="pipeline root holding params.yaml and data/")
    ap.add_argument("--system", choices=SYSTEMS, default="collision_avoidance")
    ap.add_argument("--N", type=int, default=5)
    ap.add_argument("--set", choices=EPISODE_SETS, default="validation", dest="episode_set")
    ap.add_argument("--zero", type=int, nargs="+", default=[0, 1], help="feature indices whose q is set to 0")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = ap.parse_args(argv)

    cfg = load_config(args.root / "params.yaml")
    records = Records(args.root)
    episodes = read_episode_set(cfg, args.root, args.system, args.episode_set)
    tmp = args.root / "tmp" / "vf_minimum"
    tmp.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for r in range(cfg.collect.replicates):
        path = records.fixed_value_function(args.system, args.N, r)
        if not path.is_file():
            raise UserError(f"{path}: missing; run the stage collect_fixed_horizon@{args.system} first")
        fitted = QuadraticValueFunction.load(path)
        for variant, vf in (("as fitted", fitted), (f"q{args.zero} = 0", with_zero_linear(fitted, args.zero))):
            vf_path = tmp / f"r{r}_{'fitted' if vf is fitted else 'zeroed'}.json"
            vf.save(vf_path)
            _, ep = evaluate_job(cfg, args.system, FixedHorizon(args.N), str(vf_path), True, episodes,
                                 {"replicate": r}, None)
            rows.append({"system": args.system, "N": args.N, "set": args.episode_set, "replicate": r,
                         "variant": variant, "minimiser": np.round(minimiser(vf), 3).tolist(),
                         "q": np.round(vf.q, 3).tolist(), "P_diagonal": np.round(np.diag(vf.P), 3).tolist(),
                         "mean_total": round(float(ep.total.mean()), 3),
                         "goals": int(ep.goal_reached.sum()) if "goal_reached" in ep else None,
                         "violations": int(ep.violation.sum()), "episodes": int(len(ep))})
            print(json.dumps(rows[-1]), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    from ahmpc.stages.common import cli

    cli(main)
