"""The MPC benchmark on a tiny budget: its rows, its episodes (seeded through ahmpc.seeding, the
same closed loop as the evaluation) and a timing breakdown consistent with the totals. No speed
is asserted: machines are shared."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ahmpc.agents import FixedHorizon
from ahmpc.config import SYSTEMS
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.rollout.runner import closed_loop
from ahmpc.seeding import episode_seeds, seed_sequence
from ahmpc.tools import bench

DETERMINISTIC = ("system", "mode", "N", "solves", "iterations_median", "success_rate", "fallback_rate",
                 "failure_statuses", "episodes", "steps", "violations", "goals_reached", "performance_per_episode")


@pytest.fixture(scope="module")
def small(cfg):
    return replace(cfg, mpc=replace(cfg.mpc, horizon_max=6))  # 6 NLPs instead of 50


@pytest.mark.parametrize("system", SYSTEMS)
def test_bench_rows_and_profile(small, system):
    result = bench.run(small, episodes=2, horizons=(3, 6), systems=(system,), log=lambda s: None)
    rows = result["rows"]
    assert [(r["mode"], r["N"]) for r in rows] == [("fixed", 3), ("fixed", 6), ("switching", None)]
    assert result["settings"]["seed"] == small.test.seed  # the root seed comes from params
    env = make_horizon_env(small, system)
    seeds = episode_seeds(seed_sequence(small.test.seed, "bench", system), 2)
    for r in rows:
        assert {"system", "mode", "N", "solves", "median_ms", "p90_ms", "iterations_median", "success_rate"} <= set(r)
        assert r["system"] == system and r["episodes"] == 2
        assert r["solves"] == r["steps"] - r["episodes"]  # every episode's cold first solve is left out
        assert sum(r["failure_statuses"].values()) == round((1 - r["success_rate"]) * r["solves"])
        # the solver's own time is part of the whole call; its parts are non-negative
        assert 0.0 < r["solver_median_ms"] <= r["median_ms"]
        prof = r["profile_ms"]
        assert all(v >= 0.0 for v in prof.values()), prof
        if r["mode"] == "fixed":
            # the same episodes (seeds from ahmpc.seeding) in the same closed loop as the evaluation
            steps = list(closed_loop(env, FixedHorizon(r["N"]), seeds=seeds))
            assert r["steps"] == len(steps)
            assert r["violations"] == sum(s.info["violation"] for s in steps if s.done)
            perf = 0.0
            for s in steps:
                perf += s.info["cost_performance"]
            assert r["performance_per_episode"] == perf / 2


def test_bench_is_deterministic_and_its_seeds_flow_from_the_root_seed(small):
    a = bench.run(small, episodes=1, horizons=(4,), systems=("cart_pendulum",), log=lambda s: None)
    b = bench.run(small, episodes=1, horizons=(4,), systems=("cart_pendulum",), log=lambda s: None)
    for ra, rb in zip(a["rows"], b["rows"]):
        assert {k: ra[k] for k in DETERMINISTIC} == {k: rb[k] for k in DETERMINISTIC}
    seeds, rng = bench.bench_seeds(7, "cart_pendulum", 3)
    seeds2, rng2 = bench.bench_seeds(7, "cart_pendulum", 3)
    assert seeds == seeds2 and rng.integers(1 << 30) == rng2.integers(1 << 30)
    assert seeds != bench.bench_seeds(8, "cart_pendulum", 3)[0]
    assert seeds != bench.bench_seeds(7, "collision_avoidance", 3)[0]
    assert len(set(seeds)) == 3 and not np.array_equal(seeds, [7, 8, 9])  # not seed, seed + 1, ...


@pytest.mark.skipif(not Path("/proc/cpuinfo").is_file(), reason="no /proc/cpuinfo")
def test_machine_info_names_the_cpu_that_moves_the_records():
    """The benchmark JSON says which CPU it ran on (results differ between CPU kinds,
    docs/evidence/machine_spread.md): the model and the SIMD flags of /proc/cpuinfo."""
    from ahmpc.tools.bench import machine_info

    text = Path("/proc/cpuinfo").read_text()
    model = next(line.split(":", 1)[1].strip() for line in text.splitlines() if line.startswith("model name"))
    flags = next(line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags"))
    info = machine_info()
    assert info["cpu_model"] == model
    assert info["cpu_simd"] == sorted(set(flags) & {"fma", "avx2", "avx512f"})


def test_bookkeeping_bench_times_two_ways_to_the_same_result(tmp_path):
    """The refit and recording benchmark on a tiny budget: the study's refit and the definition
    from scratch reach the same theta, the columns and the row-logged file hold the same rows
    (``same_result``), each row's ratio is the definition's median over its own."""
    from ahmpc.tools import bench_bookkeeping

    out = tmp_path / "bookkeeping.json"
    bench_bookkeeping.main(["--out", str(out), "--sizes", "400", "--rounds", "2", "--horizon", "4",
                            "--params", str(Path(__file__).resolve().parents[1] / "params.yaml")])
    rows = json.loads(out.read_text())["rows"]
    assert {(r["system"], r["part"]) for r in rows} == {(s, p) for s in SYSTEMS for p in ("refit", "record")}
    assert all(r["same_result"] is True and r["n"] == 2 for r in rows)
    for r in rows:
        definition = next(d for d in rows if d["candidate"] == "definition" and (d["system"], d["part"]) ==
                          (r["system"], r["part"]))
        assert r["ratio_to_definition"] == pytest.approx(definition["median_ms"] / r["median_ms"])
        assert r["p10_ms"] <= r["median_ms"] <= r["p90_ms"]


def test_refit_definition_is_what_the_learner_computes_after_a_changed_fit():
    """The benchmark's definition follows the fit it is given: from a different previous fit it
    gives a different theta, so ``same_theta`` is a check that can fail."""
    from ahmpc.config import load_config
    from ahmpc.systems import make_model
    from ahmpc.tools.bench_bookkeeping import refit_definition, synthetic_buffer
    from ahmpc.value_function import ValueFunctionLearner

    cfg = load_config(Path(__file__).resolve().parents[1] / "params.yaml")
    learner = ValueFunctionLearner.for_model(make_model(cfg, "cart_pendulum"), cfg)
    synthetic_buffer(learner, 300, 100, seed=1)
    first = learner.fit()
    again = refit_definition(learner, first)
    assert np.array_equal(learner.fit().theta, again.theta)
    other = refit_definition(learner, type(first)(P=2 * first.P, q=first.q, c=first.c))
    assert not np.array_equal(other.theta, again.theta)


def test_each_machine_kind_has_its_own_benchmark_folder(cfg):
    """Benchmarks of different CPU kinds never share a file: the folder names the model and the
    widest SIMD level that moves results; the default file names say which solver options ran."""
    from ahmpc.config import with_solver_options
    from ahmpc.tools.bench import variant_name
    from ahmpc.tools.machine_kind import kind

    assert kind("AMD EPYC", ["avx2", "fma"]) == "amd_epyc_avx2"
    assert kind("AMD EPYC", ["avx2", "avx512f", "fma"]) == "amd_epyc_avx512"
    assert kind("Intel(R) Xeon(R) Processor", ["avx2", "avx512f", "fma"]) == "intel_xeon_avx512"
    assert kind("Intel(R) Core(TM) i7-8650U CPU @ 1.90GHz", ["avx2", "fma"]) == "intel_core_i7_8650u_1_90ghz_avx2"
    assert kind(None, []) == "unknown_nosimd"
    compiled = with_solver_options(cfg, SYSTEMS, solver="fatrop", jit=True)
    names = [variant_name(with_solver_options(compiled, SYSTEMS, **o), SYSTEMS)
             for o in ({}, {"solver": "ipopt"}, {"jit": False}, {"solver": "ipopt", "jit": False})]
    assert names == ["mpc", "mpc_ipopt", "mpc_vm", "mpc_ipopt_vm"]
    # named by what the benchmarked systems run, whichever flags set it
    one_vm = with_solver_options(compiled, ["cart_pendulum"], jit=False)
    assert variant_name(one_vm, ["collision_avoidance"]) == "mpc" and variant_name(one_vm, SYSTEMS) == "mpc_vm"

