"""Where the MPC's solve time goes in a study: ``python -m ahmpc.tools.solve_split ROOT``.

Reads the step records of a project root after ``dvc repro`` (``data/fixed/<system>/r*/N*/
transitions.parquet`` of the collection, ``data/eval/<system>/*_steps.parquet`` of the
evaluations) and prints a Markdown table per system and record set: steps, steps whose solve
failed (every solver and start tried, the shifted plan applied), the summed solve time
(``solve_time_s``: every solver and start of a step) and the share of it spent on the failed
steps, and, where the records have it, how often the fallback solver ran and how often it
rescued the step (a successful solve after the primary failed).

What it is for: planning speed work. A failed step runs the primary solver to its failure and
then the fallback to its own; when the NLP is infeasible (the cart-pendulum's pole past the
point where the bounds can hold) both fail, and the time buys nothing the record keeps.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq

COLUMNS = ["solve_time_s", "success", "fallback_used"]


def split(df: pd.DataFrame) -> dict[str, float]:
    """The numbers of one record set (``fallback_used`` optional)."""
    ok = df["success"].astype(bool)
    total = float(df["solve_time_s"].sum())
    failed = float(df.loc[~ok, "solve_time_s"].sum())
    out = {"steps": int(len(df)), "failed_steps": int((~ok).sum()), "solve_s": total, "failed_solve_s": failed,
           "failed_share": failed / total if total > 0 else float("nan")}
    if "fallback_used" in df:
        fb = df["fallback_used"].astype(bool)
        out["fallback_used"] = int(fb.sum())
        out["fallback_rescued"] = int((fb & ok).sum())
    return out


def _read(path: Path) -> pd.DataFrame:
    have = pq.read_schema(path).names
    return pd.read_parquet(path, columns=[c for c in COLUMNS if c in have])


def record_sets(root: Path) -> dict[tuple[str, str], pd.DataFrame]:
    """``(system, set)`` -> the concatenated steps: ``collection N=<n>`` per horizon (all
    replicates), ``evaluation <name>`` per evaluation table."""
    sets: dict[tuple[str, str], list[pd.DataFrame]] = {}
    for path in sorted((root / "data" / "fixed").glob("*/r*/N*/transitions.parquet")):
        system, horizon = path.parts[-4], path.parts[-2]
        sets.setdefault((system, f"collection N={horizon[1:]}"), []).append(_read(path))
    for path in sorted((root / "data" / "eval").glob("*/*_steps.parquet")):
        sets.setdefault((path.parts[-2], f"evaluation {path.stem.removesuffix('_steps')}"), []).append(_read(path))

    def order(key: tuple[str, str]):
        system, name = key
        n = int(name.split("=")[1]) if name.startswith("collection") else 10**6
        return system, n, name
    return {k: pd.concat(sets[k], ignore_index=True) for k in sorted(sets, key=order)}


def table(root: Path) -> str:
    rows = ["| system | records | steps | failed steps | solve s | on failed steps | fallback ran | rescued |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for (system, name), df in record_sets(root).items():
        s = split(df)
        fb = (str(s["fallback_used"]), str(s["fallback_rescued"])) if "fallback_used" in s else ("–", "–")
        rows.append(f"| {system} | {name} | {s['steps']:,} | {s['failed_steps']:,} | {s['solve_s']:.0f} | "
                    f"{s['failed_solve_s']:.0f} ({100 * s['failed_share']:.0f} %) | {fb[0]} | {fb[1]} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ahmpc.tools.solve_split", description=__doc__.splitlines()[0])
    p.add_argument("root", type=Path, help="a project root after dvc repro (its data/ folder)")
    args = p.parse_args(argv)
    if not (args.root / "data").is_dir():
        print(f"solve_split: {args.root / 'data'} is not a folder (run dvc repro first)", file=sys.stderr)
        return 2
    if not record_sets(args.root):
        print(f"solve_split: no step records under {args.root / 'data'}", file=sys.stderr)
        return 2
    print(table(args.root))
    return 0


if __name__ == "__main__":
    sys.exit(main())
