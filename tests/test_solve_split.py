"""ahmpc.tools.solve_split: the solve-time split of hand-made step records."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from ahmpc.tools import solve_split


def _write(path: Path, df: pd.DataFrame) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_parquet(path)


def test_split_counts_failed_steps_and_rescues(tmp_path: Path, capsys) -> None:
    # collection: two replicates of N=5, the fallback column absent (as in transitions.parquet)
    _write(tmp_path / "data/fixed/cart_pendulum/r0/N5/transitions.parquet",
           pd.DataFrame({"solve_time_s": [0.001, 0.010], "success": [True, False], "z0": [0.0, 1.0]}))
    _write(tmp_path / "data/fixed/cart_pendulum/r1/N5/transitions.parquet",
           pd.DataFrame({"solve_time_s": [0.002, 0.007], "success": [True, False], "z0": [0.0, 1.0]}))
    _write(tmp_path / "data/fixed/cart_pendulum/r0/N10/transitions.parquet",
           pd.DataFrame({"solve_time_s": [0.004], "success": [True]}))
    # evaluation: one rescue (fallback ran, step succeeded), one failure after the fallback
    _write(tmp_path / "data/eval/cart_pendulum/fixed_steps.parquet",
           pd.DataFrame({"solve_time_s": [1.0, 2.0, 5.0], "success": [True, True, False],
                         "fallback_used": [False, True, True]}))
    sets = solve_split.record_sets(tmp_path)
    assert list(sets) == [("cart_pendulum", "collection N=5"), ("cart_pendulum", "collection N=10"),
                          ("cart_pendulum", "evaluation fixed")]  # horizons in numeric order
    s = solve_split.split(sets[("cart_pendulum", "collection N=5")])
    assert (s["steps"], s["failed_steps"]) == (4, 2) and "fallback_used" not in s
    assert s["solve_s"] == pytest.approx(0.020) and s["failed_share"] == pytest.approx(0.85)
    e = solve_split.split(sets[("cart_pendulum", "evaluation fixed")])
    assert (e["fallback_used"], e["fallback_rescued"], e["failed_steps"]) == (2, 1, 1)
    assert e["failed_solve_s"] == 5.0 and e["failed_share"] == pytest.approx(5 / 8)
    assert solve_split.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| cart_pendulum | evaluation fixed | 3 | 1 | 8 | 5 (62 %) | 2 | 1 |" in out


def test_a_root_without_records_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    assert solve_split.main([str(tmp_path)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "data").mkdir()
    assert solve_split.main([str(tmp_path)]) == 2
    assert "no step records" in capsys.readouterr().err
