"""What does the fallback solver change? ``python -m ahmpc.tools.fallback_effect ROOT``.

    python -m ahmpc.tools.fallback_effect ROOT [--system cart_pendulum] [--set validation]
                                               [--fallback ipopt|none] [--horizons 5 10 15]

Runs the fixed horizons of a finished study (ROOT: a project root after ``dvc repro``, with
``params.yaml``, the stored episode sets and the collection's value functions) on one stored
episode set, every replicate's value function and none, twice per job, interleaved: with the
study's own ``mpc.<system>.fallback`` and with ``--fallback`` (default: ``ipopt`` if the study's
own is ``none``, else ``none``). Prints a Markdown table per
horizon: episodes, steps where every solver failed, episodes whose total differs between the
two (and by how much at most), and the process CPU time of each (less sensitive to other work
on the machine than wall time, not immune: under load rows without any failed step differed by
up to 20 %; compare the two columns of a row, and measure on an idle machine for a speed claim). The first run is also checked against ROOT's stored episode
records (``reports/eval/<system>_fixed_episodes.csv``): it must reproduce them exactly, or the
comparison is not of the study's runs and the tool says so.

Written for the cart-pendulum, whose IPOPT fallback ran on every failed step of study6 and
rescued none of the fixed-horizon ones (``docs/evidence/solve_time_split_study6.md``; from study8
on its default is ``none``); the episode set defaults to ``validation``, where design choices
are made.
"""

from __future__ import annotations

import argparse
import sys
import time
import typing
from pathlib import Path

import numpy as np
import pandas as pd

from ahmpc.agents import FixedHorizon
from ahmpc.config import SYSTEMS, SolverConfig, load_config, with_solver_options
from ahmpc.evaluation.jobs import evaluate_job
from ahmpc.evaluation.records import Records, fixed_labels
from ahmpc.stages.inputs import read_episode_set

KEY = ["policy", "replicate", "vf", "episode"]


def differences(a: pd.DataFrame, b: pd.DataFrame) -> tuple[int, float]:
    """Episodes (matched on policy, replicate, vf, episode) whose ``total`` differs, and the
    largest absolute difference (0 if none). Raises if the two do not have the same episodes."""
    m = a[KEY + ["total"]].merge(b[KEY + ["total"]], on=KEY, suffixes=("_a", "_b"), how="outer", indicator=True)
    if not (m["_merge"] == "both").all():
        raise ValueError(f"{int((m['_merge'] != 'both').sum())} episodes are on one side only")
    d = (m.total_a - m.total_b).abs()
    return int((d != 0).sum()), float(d.max()) if len(d) else 0.0


def run(cfg, root: Path, system: str, N: int, episode_set: str, episodes: list) -> tuple[pd.DataFrame, float]:
    """Every replicate's value function and none on ``episodes`` at horizon ``N``; the episode
    rows and the process CPU time."""
    t0 = time.process_time()
    out = []
    for r in [*range(cfg.collect.replicates), -1]:
        vf = Records(root).fixed_value_function(system, N, r) if r >= 0 else None
        _, eps = evaluate_job(cfg, system, FixedHorizon(N), str(vf) if vf else None, r >= 0, episodes,
                              fixed_labels(N, r, episode_set), None)
        out.append(eps)
    return pd.concat(out, ignore_index=True), time.process_time() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ahmpc.tools.fallback_effect", description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="a project root after dvc repro")
    ap.add_argument("--system", choices=SYSTEMS, default="cart_pendulum")
    ap.add_argument("--set", dest="episode_set", default="validation", help="stored episode set (default: validation)")
    ap.add_argument("--fallback", choices=typing.get_args(typing.get_type_hints(SolverConfig)["fallback"]),
                    help="the alternative mpc.<system>.fallback (default: ipopt if the study's is none, else none)")
    ap.add_argument("--horizons", type=int, nargs="*", help="default: the study's collection horizons")
    args = ap.parse_args(argv)
    stored_path = args.root / "reports" / "eval" / f"{args.system}_fixed_episodes.csv"
    if not stored_path.is_file():
        print(f"fallback_effect: {stored_path} not found (run dvc repro in {args.root} first)", file=sys.stderr)
        return 2
    cfg = load_config(args.root / "params.yaml")
    own = getattr(cfg.mpc, args.system).fallback
    args.fallback = args.fallback or ("ipopt" if own == "none" else "none")
    if args.fallback == own:
        print(f"fallback_effect: --fallback {own} is the study's own mpc.{args.system}.fallback: nothing to compare",
              file=sys.stderr)
        return 2
    alt = with_solver_options(cfg, [args.system], fallback=args.fallback)
    episodes = read_episode_set(cfg, args.root, args.system, args.episode_set)
    stored = pd.read_csv(stored_path)
    stored = stored[stored.set == args.episode_set]
    print(f"{args.system}, {args.episode_set} set ({len(episodes)} episodes), fallback {own} against {args.fallback}")
    print(f"| N | episodes | failed steps | totals differ (max abs.) | CPU s, {own} | CPU s, {args.fallback} |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    reproduced, sums = True, np.zeros(2)
    for N in args.horizons or cfg.collect.horizons:
        a, cpu_a = run(cfg, args.root, args.system, N, args.episode_set, episodes)
        b, cpu_b = run(alt, args.root, args.system, N, args.episode_set, episodes)
        n_stored, _ = differences(a, stored[stored.policy == f"N={N}"])
        reproduced &= n_stored == 0
        n, dmax = differences(a, b)
        sums += (cpu_a, cpu_b)
        print(f"| {N} | {len(a)} | {int(a.solver_failures.sum())} | {n} ({dmax:.3g}) | {cpu_a:.1f} | {cpu_b:.1f} |",
              flush=True)
    print(f"| all | | | | {sums[0]:.1f} | {sums[1]:.1f} |")
    if not reproduced:
        print(f"fallback_effect: the runs with fallback {own} do not reproduce {stored_path} "
              "(another code or machine): the comparison is not of the study's runs", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
