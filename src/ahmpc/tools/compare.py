"""Are two pipeline runs the same? ``python -m ahmpc.tools.compare ROOT_A ROOT_B``.

Compares, file by file, the records two project roots (for instance two quick profiles,
``python -m ahmpc.tools.quick --project CHECKOUT --dir ROOT``, of two commits) have in common:
episode and step tables (``reports/**/*.csv``, ``reports/**/*.parquet``, ``data/**/*.parquet``) column by column
and exactly, leaving out measured wall times, and value functions (``data/**/value_function.json``)
byte for byte. Used to show that a change of code leaves the results untouched (then
``dvc commit`` may record the new dependency hashes without rerunning the stages).
Exit status 1 if anything differs or a file is missing on one side.

``--metrics``: instead, the numbers of both runs' ``reports/metrics.json`` side by side, every
leaf that differs (a Markdown table, key path, A, B, B - A), for instance two full studies that
differ only at floating-point level (the spread of a result under such a change).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

SKIP_DIRS = {"timings", "bench"}  # wall times only


def is_timing(column: str) -> bool:
    return column == "wall_s" or "time" in column or column.endswith("_ms")


def compare_frames(a: pd.DataFrame, b: pd.DataFrame) -> str | None:
    """``None`` if equal outside timing columns, else what differs."""
    if list(a.columns) != list(b.columns):
        return f"columns differ: {sorted(set(a.columns) ^ set(b.columns))}"
    if len(a) != len(b):
        return f"{len(a)} rows against {len(b)}"
    for c in (c for c in a.columns if not is_timing(c)):
        x, y = a[c].to_numpy(), b[c].to_numpy()
        if x.dtype == object or y.dtype == object:
            same = np.array([str(u) == str(v) for u, v in zip(x, y)])
        else:
            same = (x == y) | (pd.isna(x) & pd.isna(y))
        if not np.all(same):
            return f"column {c!r} differs in {int((~same).sum())} rows"
    return None


def record_files(root: Path) -> list[Path]:
    files = [*root.glob("reports/**/*.csv"), *root.glob("reports/**/*.parquet"), *root.glob("data/**/*.parquet"),
             *root.glob("data/**/value_function.json")]
    return sorted(p.relative_to(root) for p in files if not SKIP_DIRS & set(p.relative_to(root).parts))


def compare(a: Path, b: Path, log=print) -> int:
    """Number of differing or one-sided files."""
    fa, fb = set(record_files(a)), set(record_files(b))
    bad = 0
    for rel in sorted(fa ^ fb):
        log(f"only in {'A' if rel in fa else 'B'}: {rel}")
        bad += 1
    for rel in sorted(fa & fb):
        if rel.suffix == ".json":
            diff = None if (a / rel).read_bytes() == (b / rel).read_bytes() else "bytes differ"
        else:
            read = pd.read_csv if rel.suffix == ".csv" else pd.read_parquet
            diff = compare_frames(read(a / rel), read(b / rel))
        log(f"{'DIFF' if diff else 'same'} {rel}" + (f": {diff}" if diff else ""))
        bad += diff is not None
    log(f"{len(fa & fb)} files compared, {bad} differ or are one-sided")
    return bad


def leaves(obj, prefix: str = "") -> dict[str, object]:
    """``{"a.b.0": value}`` for every leaf of nested dicts and lists (JSON)."""
    if isinstance(obj, dict):
        return {k: v for key, sub in obj.items() for k, v in leaves(sub, f"{prefix}{key}.").items()}
    if isinstance(obj, list):
        return {k: v for i, sub in enumerate(obj) for k, v in leaves(sub, f"{prefix}{i}.").items()}
    return {prefix[:-1]: obj}


def metrics_differences(a: dict, b: dict) -> list[tuple[str, object, object]]:
    """``(key, A, B)`` for every leaf of two metrics dicts that differs or is on one side only
    (missing: ``None``), in key order; equal floats (NaN included, as JSON ``null``) are equal."""
    la, lb = leaves(a), leaves(b)
    return [(k, la.get(k), lb.get(k)) for k in sorted(la.keys() | lb.keys()) if la.get(k) != lb.get(k)]


def metrics_table(diffs: list[tuple[str, object, object]]) -> str:
    def cell(v) -> str:
        return "–" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v))

    def delta(x, y) -> str:
        num = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (x, y))
        return f"{y - x:+.3g}" if num and math.isfinite(y - x) else ""

    rows = [f"| {k} | {cell(x)} | {cell(y)} | {delta(x, y)} |" for k, x, y in diffs]
    return "\n".join(["| key | A | B | B - A |", "|---|---:|---:|---:|", *rows])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ahmpc.tools.compare", description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--metrics", action="store_true",
                   help="print the leaves of reports/metrics.json that differ (Markdown), not the records")
    args = p.parse_args(argv)
    for root in (args.a, args.b):
        if not root.is_dir():
            p.error(f"{root} is not a directory")
    if args.metrics:
        paths = [root / "reports" / "metrics.json" for root in (args.a, args.b)]
        for path in paths:
            if not path.is_file():
                p.error(f"{path} not found (stage `report`)")
        ma, mb = (json.loads(path.read_text()) for path in paths)
        diffs = metrics_differences(ma, mb)
        print(metrics_table(diffs))
        print(f"\n{len(diffs)} of {len(leaves(ma).keys() | leaves(mb).keys())} values differ")
        return 1 if diffs else 0
    return 1 if compare(args.a, args.b) else 0


if __name__ == "__main__":
    sys.exit(main())
