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


def test_metrics_mode_lists_exactly_the_numbers_that_differ(tmp_path: Path, capsys):
    import json

    from ahmpc.tools.compare import metrics_differences

    a = {"s": {"gain": {"mean": 1.5, "ci95": [1.0, 2.0]}, "verdict": "confirmed", "n": 10, "none": None}}
    b = {"s": {"gain": {"mean": 1.5, "ci95": [0.5, 2.0]}, "verdict": "contradicted", "n": 10, "none": None, "new": 3}}
    assert metrics_differences(a, b) == [("s.gain.ci95.0", 1.0, 0.5), ("s.new", None, 3),
                                         ("s.verdict", "confirmed", "contradicted")]
    assert metrics_differences(a, a) == []
    for name, m in (("a", a), ("b", b)):
        (tmp_path / name / "reports").mkdir(parents=True)
        (tmp_path / name / "reports" / "metrics.json").write_text(json.dumps(m))
    assert main(["--metrics", str(tmp_path / "a"), str(tmp_path / "a")]) == 0
    assert main(["--metrics", str(tmp_path / "a"), str(tmp_path / "b")]) == 1
    out = capsys.readouterr().out
    assert "| s.gain.ci95.0 | 1 | 0.5 | -0.5 |" in out and "3 of 7 values differ" in out
