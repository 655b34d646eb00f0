"""Two studies' fixed-horizon episode records, row by row, and the choices they lead to.

    PYTHONPATH=src python docs/evidence/machine_spread/compare_records.py NAME_A=CSV_A NAME_B=CSV_B

``CSV_*``: a ``reports/eval/<system>_fixed_episodes.csv`` (a path, or ``REV:path`` for a git
revision of this repository). Rows are matched on (set, N_fixed, replicate, vf, episode);
prints, per value-function setting, how many totals are bit-equal, how far the others moved and
how many goal or violation outcomes changed, then each study's best fixed horizon on the
validation set (the report's rule) and its validation means.
"""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pandas as pd

from ahmpc.evaluation import intervals as st

KEY = ["set", "N_fixed", "replicate", "vf", "episode"]


def read(spec: str) -> pd.DataFrame:
    if ":" in spec and not spec.startswith("/"):
        return pd.read_csv(io.StringIO(subprocess.run(["git", "show", spec], capture_output=True, text=True,
                                                      check=True).stdout))
    return pd.read_csv(spec)


def main(a_spec: str, b_spec: str) -> None:
    (na, pa), (nb, pb) = (s.split("=", 1) for s in (a_spec, b_spec))
    a, b = read(pa), read(pb)
    m = a.merge(b, on=KEY, suffixes=("_a", "_b"))
    print(f"{na} against {nb}: {len(m)} matched rows ({len(a)} / {len(b)})\n")
    print("| value function | rows | bit-equal totals | rel. diff <= 1e-9 | 1e-9 .. 1e-6 | > 1e-6 | largest rel. diff | goal or violation changes |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for vf, d in m.groupby("vf"):
        rel = ((d.total_a - d.total_b).abs() / d.total_a.abs().clip(lower=1e-12)).to_numpy()
        outcome = (d.goal_reached_a.fillna(False) != d.goal_reached_b.fillna(False)) | (d.violation_a != d.violation_b)
        big = d.iloc[int(np.argmax(rel))]
        print(f"| {'with' if vf else 'without'} | {len(d)} | {int((rel == 0).sum())} | {int(((rel > 0) & (rel <= 1e-9)).sum())} "
              f"| {int(((rel > 1e-9) & (rel <= 1e-6)).sum())} | {int((rel > 1e-6).sum())} "
              f"| {rel.max():.2g} ({big.set} N = {int(big.N_fixed)}, episode {int(big.episode)}: {big.total_a:.2f} -> {big.total_b:.2f}) "
              f"| {int(outcome.sum())} |")
    print()
    for name, d in ((na, a), (nb, b)):
        val = d[(d["set"] == "validation") & d.vf.astype(bool)]
        means = st.fixed_horizon_means(val, run="replicate").sort_values()
        print(f"- {name}: best fixed horizon on validation N = {st.best_fixed_horizon(val, run='replicate')}; "
              + ", ".join(f"N = {int(N)} {v:.2f}" for N, v in means.head(5).items()))


if __name__ == "__main__":
    main(*sys.argv[1:3])
