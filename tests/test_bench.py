"""The MPC benchmark on a tiny budget: the rows the foundation issue asks for, and a timing
breakdown that is consistent with the totals (no speed is asserted: machines are shared)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from ahmpc.tools import bench
from ahmpc.config import load_config

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


@pytest.mark.parametrize("system", bench.SYSTEMS)
def test_bench_rows_and_profile(cfg, system):
    cfg = replace(cfg, mpc=replace(cfg.mpc, horizon_max=6))  # 6 NLPs instead of 50
    result = bench.run(cfg, episodes=1, horizons=(3, 6), systems=(system,), log=lambda s: None)
    rows = result["rows"]
    assert [(r["mode"], r["N"]) for r in rows] == [("fixed", 3), ("fixed", 6), ("switching", None)]
    for r in rows:
        assert {"system", "mode", "N", "solves", "median_ms", "p90_ms", "iterations_median", "success_rate"} <= set(r)
        assert r["system"] == system and r["solves"] > 0 and 0.0 <= r["success_rate"] <= 1.0
        assert r["median_ms"] <= r["p90_ms"]
        assert sum(r["failure_statuses"].values()) == round((1 - r["success_rate"]) * r["solves"])
        # the solver's own time is part of the whole call; its parts are non-negative
        assert 0.0 < r["solver_median_ms"] <= r["median_ms"]
        prof = r["profile_ms"]
        assert all(v >= 0.0 for v in prof.values()), prof
        assert prof["nlp_hess_l"] <= r["solver_median_ms"] * 1.5  # medians of parts, not exact sums
