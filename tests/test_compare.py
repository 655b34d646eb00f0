"""``python -m ahmpc.tools.compare``: records equal up to wall times are the same run."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ahmpc.tools.compare import compare, main


def _root(path: Path, total: list[float], wall: list[float]) -> Path:
    (path / "reports" / "eval").mkdir(parents=True)
    pd.DataFrame({"total": total, "mean_solve_time_ms": wall, "wall_s": wall}).to_csv(
        path / "reports" / "eval" / "x_episodes.csv", index=False)
    (path / "data" / "fixed").mkdir(parents=True)
    (path / "data" / "fixed" / "value_function.json").write_text('{"P": [1.0]}')
    return path


def test_timing_columns_are_ignored_and_values_are_not(tmp_path: Path):
    a = _root(tmp_path / "a", [1.0, 2.0], [0.1, 0.2])
    b = _root(tmp_path / "b", [1.0, 2.0], [0.3, 0.9])  # other wall times only
    c = _root(tmp_path / "c", [1.0, 2.0 + 1e-12], [0.1, 0.2])  # a result differs
    assert compare(a, b, log=lambda s: None) == 0 and main([str(a), str(b)]) == 0
    assert compare(a, c, log=lambda s: None) == 1 and main([str(a), str(c)]) == 1
    (c / "data" / "fixed" / "extra.parquet").parent.mkdir(exist_ok=True)
    pd.DataFrame({"x": [1]}).to_parquet(c / "data" / "fixed" / "extra.parquet")
    assert compare(a, c, log=lambda s: None) == 2  # plus a file only one side has
