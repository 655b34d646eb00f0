"""ahmpc.tools.fallback_effect: the episode comparison and the input check (the runs themselves
are the evaluation stage's, tested in test_pipeline)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from ahmpc.tools import fallback_effect


def _eps(totals, replicates=(0, 0, -1)) -> pd.DataFrame:
    return pd.DataFrame({"policy": "N=5", "replicate": list(replicates), "vf": [r >= 0 for r in replicates],
                         "episode": [0, 1, 0], "total": totals})


def test_differences_counts_episodes_whose_total_moved() -> None:
    a = _eps([1.0, 2.0, 3.0])
    assert fallback_effect.differences(a, _eps([1.0, 2.0, 3.0])) == (0, 0.0)
    assert fallback_effect.differences(a, _eps([1.0, 2.5, 2.0])) == (2, 1.0)
    # matched on the key, not on the row order
    assert fallback_effect.differences(a, _eps([1.0, 2.0, 3.0]).iloc[::-1]) == (0, 0.0)


def test_differences_refuses_episodes_on_one_side_only() -> None:
    with pytest.raises(ValueError, match="1 episodes are on one side only"):
        fallback_effect.differences(_eps([1.0, 2.0, 3.0]), _eps([1.0, 2.0, 3.0]).iloc[:2])


def test_a_root_without_records_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    assert fallback_effect.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cart_pendulum_fixed_episodes.csv not found" in err and err.count("\n") == 1


def test_comparing_the_study_s_own_fallback_with_itself_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    """The stored records exist, the alternative is the study's own fallback: refused before any run."""
    import shutil

    (tmp_path / "reports" / "eval").mkdir(parents=True)
    (tmp_path / "reports" / "eval" / "cart_pendulum_fixed_episodes.csv").write_text("N\n")
    from ahmpc.config import load_config

    params = Path(__file__).resolve().parents[1] / "params.yaml"
    shutil.copy(params, tmp_path / "params.yaml")
    own = load_config(params).mpc.cart_pendulum.fallback  # whatever the default is
    assert fallback_effect.main([str(tmp_path), "--fallback", own]) == 2
    err = capsys.readouterr().err
    assert f"--fallback {own} is the study's own mpc.cart_pendulum.fallback" in err and err.count("\n") == 1
