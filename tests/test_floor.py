"""A stage's tally, split and floor (:mod:`ahmpc.tally`, :mod:`ahmpc.runtime.floor`):
known answers on hand-made benchmarks and tallies, counts gathered in the pool's workers."""

from __future__ import annotations

import json
import time

import pytest

from ahmpc.rollout.records import Records
from ahmpc.runtime import floor, timing
from ahmpc.runtime.pool import run_pool
from ahmpc.tally import PARTS, TALLY, empty, total
from ahmpc.runtime.timing import Timer

KIND = "Kind A"  # the machine kind the hand-made stage "runs" on (timing.cpu_info is patched)
CART = "cart_pendulum/fatrop/jit"


SIMD = ["avx2"]  # its SIMD extensions


def write_benches(root, cpu_model: str = KIND, cpu_simd: list[str] | None = SIMD, folder: str = "") -> None:
    """An MPC benchmark of the cart-pendulum (fatrop, compiled) measured at N = 1, 5, 10 (1, 3,
    4 ms) and a SAC benchmark (sbx gradient step 10 ms), both on ``cpu_model`` with ``cpu_simd``
    (``None``: not recorded), in ``reports/bench/<folder>``."""
    bench = root / "reports" / "bench" / folder
    bench.mkdir(parents=True, exist_ok=True)
    machine = {"cpu_model": cpu_model, **({"cpu_simd": cpu_simd} if cpu_simd is not None else {})}
    rows = [{"system": "cart_pendulum", "mode": "fixed", "N": N, "median_ms": ms} for N, ms in ((1, 1.0), (5, 3.0), (10, 4.0))]
    rows.append({"system": "cart_pendulum", "mode": "switching", "N": None, "median_ms": 99.0})
    (bench / "mpc.json").write_text(json.dumps({
        "machine": machine,
        "settings": {"solvers": {"cart_pendulum": {"solver": "fatrop", "jit": True}}}, "rows": rows}))
    (bench / "sac.json").write_text(json.dumps({"machine": machine, "rows": [
        {"system": "cart_pendulum", "candidate": "sbx", "what": "train", "median_ms": 10.0},
        {"system": "cart_pendulum", "candidate": "sbx", "what": "predict", "median_ms": 0.1}]}))


def job_work(calls: dict[str, int], gradient_steps: int = 0, solver_s: float = 0.0) -> dict:
    work = empty()
    work["calls"][CART] = dict(calls)
    work["solves"][CART] = dict(calls)
    if gradient_steps:
        work["gradient_steps"]["cart_pendulum/sbx"] = gradient_steps
    work["wall_s"]["solver_ok"] = work["cpu_s"]["solver_ok"] = solver_s
    return {"wall_s_job": 2 * solver_s, "cpu_s_job": 2 * solver_s, "work": work}


@pytest.fixture
def machine(monkeypatch):
    monkeypatch.setattr(timing, "cpu_info", lambda: (KIND, SIMD))


def hand_made_stage(root) -> dict:
    """Two jobs in a pool of two workers, some work in the stage process; the stage's timing file."""
    with Timer(root, "stage"):
        pool = TALLY.add_pool("jobs", jobs=2, workers=2)
        TALLY.add_job(pool, job_work({"5": 600, "3": 500}, solver_s=0.01))
        TALLY.add_job(pool, job_work({"5": 400}, gradient_steps=100, solver_s=0.02))
        for _ in range(250):
            TALLY.call(CART, 10)
    return json.loads(Records(root).timing("stage").read_text())


def test_floor_is_the_calls_and_gradient_steps_at_the_benchmark_medians(tmp_path, machine):
    write_benches(tmp_path)
    t = hand_made_stage(tmp_path)
    # pool: (1000 calls at N=5 x 3 ms + 500 at N=3, halfway between 1 and 3 ms: 2 ms, + 100 gradient
    # steps x 10 ms) / 2 workers = 2.5 s; stage process: 250 calls at N=10 x 4 ms = 1 s
    assert t["floor_s"] == pytest.approx(3.5)
    assert t["ratio"] == pytest.approx(t["wall_s_total"] / 3.5)
    assert t["floor_reason"] is None
    assert t["floor_basis"]["benchmarks"] == {CART: "mpc.json", "cart_pendulum/sbx": "sac.json"}
    assert t["cpu_model"] == KIND and t["workers"] == 2
    assert t["calls"] == {CART: {"5": 1000, "3": 500, "10": 250}}
    assert total(t["solves"]) == 1500 and t["gradient_steps"] == {"cart_pendulum/sbx": 100}
    wall = t["split"]["wall_s"]
    assert wall["solver_ok"] == pytest.approx(0.03 / 2)  # summed over the workers, divided by them
    assert wall["other_in_jobs"] == pytest.approx((0.06 - 0.03) / 2)
    assert sum(wall.values()) == pytest.approx(t["wall_s_total"])  # the parts add up to the wall time
    assert set(wall) == {*PARTS, "other_in_jobs", "outside_jobs"}
    assert t["split"]["cpu_s"]["other_in_jobs"] == pytest.approx(0.03)


def test_floor_table_of_a_hand_made_timing_folder(tmp_path, machine, capsys):
    from ahmpc.tools.floor import main

    write_benches(tmp_path)
    t = hand_made_stage(tmp_path)
    timings = tmp_path / "reports" / "timings"
    (timings / "figures.json").write_text(json.dumps({"stage": "figures", "wall_s": 7.0}))  # no counts, no floor
    rows = {r["stage"]: r for r in floor.rows(tmp_path)}
    assert set(rows) == {"stage", "figures"}
    assert rows["stage"]["floor s"] == pytest.approx(3.5)
    assert (rows["stage"]["calls"], rows["stage"]["solves"], rows["stage"]["grad steps"]) == (1750, 1500, 100)
    assert rows["figures"]["wall s"] == 7.0 and rows["figures"]["floor s"] is None and rows["figures"]["calls"] is None
    assert main([str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("| stage | wall s | floor s | ratio |")
    stage_line = next(line for line in lines if line.startswith("| stage | 0"))
    cells = [c.strip() for c in stage_line.strip("|").split("|")]
    assert cells[2:8] == ["3.50", f"{t['ratio']:.2f}", "0", "1750", "1500", "100"]
    assert "| figures | 7.00 | - |" in "\n".join(lines)
    cpu_line = lines[lines.index("CPU seconds, summed over all processes:") + 4]  # after the heading row and rule
    assert cpu_line.startswith("| stage | ")
    assert float(cpu_line.split("|")[3]) == pytest.approx(0.03, abs=0.005)  # solver_ok: 0.01 + 0.02 CPU s


@pytest.mark.parametrize("change, why", [("machine", "measured on 'Kind A'"), ("horizon", "outside the measured")])
def test_no_floor_rather_than_a_wrong_one(tmp_path, machine, change, why):
    write_benches(tmp_path, cpu_model="Kind B" if change == "machine" else KIND)
    with Timer(tmp_path, "stage"):
        TALLY.call(CART, 20 if change == "horizon" else 5)
    t = json.loads(Records(tmp_path).timing("stage").read_text())
    assert t["floor_s"] is None and t["ratio"] is None
    assert why in t["floor_reason"]
    assert total(t["calls"]) == 1  # the counts are written all the same


def test_a_floor_from_a_benchmark_measured_after_the_stage(tmp_path, machine, capsys):
    """A stage that ran before its benchmark existed: its own file keeps ``floor_s: null``; the tool
    computes the floor later from the recorded work counts, by the same rule, and writes nothing."""
    from ahmpc.tools.floor import main, recomputed

    with Timer(tmp_path, "stage"):
        pool = TALLY.add_pool("jobs", jobs=2, workers=2)
        TALLY.add_job(pool, job_work({"5": 600, "3": 500}))
        TALLY.add_job(pool, job_work({"5": 400}))
    path = Records(tmp_path).timing("stage")
    before = path.read_text()
    assert json.loads(before)["floor_s"] is None and recomputed(tmp_path) == []  # no benchmark yet
    write_benches(tmp_path)
    (later,) = recomputed(tmp_path)
    assert later["floor s"] == pytest.approx((1000 * 3.0 + 500 * 2.0) / 1e3 / 2)  # 2 s over 2 workers
    assert later["ratio"] == pytest.approx(json.loads(before)["wall_s_total"] / later["floor s"])
    assert later["benchmarks"] == f"{CART}: mpc.json"
    assert main([str(tmp_path)]) == 0
    assert f"| stage | {later['wall s']:.2f} | 2.00 | {later['ratio']:.2f} | {CART}: mpc.json |" in capsys.readouterr().out
    assert path.read_text() == before
    write_benches(tmp_path, cpu_model="Kind B")  # a benchmark of another machine kind gives no floor
    assert recomputed(tmp_path) == []


def test_every_floor_again_against_another_benchmark_folder(tmp_path, machine, capsys):
    """``--bench DIR``: a stage that has its floor gets it again from its recorded counts against the
    benchmarks in DIR (one twice as slow here), with both machines' SIMD extensions; nothing is written."""
    from ahmpc.tools.floor import main, recomputed

    write_benches(tmp_path)
    with Timer(tmp_path, "stage"):
        TALLY.call(CART, 5)
        TALLY.call(CART, 10)
    path = Records(tmp_path).timing("stage")
    own = json.loads(path.read_text())
    own["cpu_simd"] = ["avx2", "fma"]  # the stage's machine, as its timing file names it
    path.write_text(json.dumps(own))
    before = path.read_text()
    assert own["floor_s"] == pytest.approx((3.0 + 4.0) / 1e3)
    other = tmp_path / "other"
    write_benches(other)
    bench = other / "reports" / "bench"
    data = json.loads((bench / "mpc.json").read_text())
    data["machine"]["cpu_simd"] = ["fma", "avx2"]  # the stage's machine kind (the order does not matter)
    for r in data["rows"]:
        r["median_ms"] *= 2
    (bench / "mpc.json").write_text(json.dumps(data))
    assert recomputed(tmp_path) == []  # the stage has its floor: nothing to recompute without --bench
    (row,) = recomputed(tmp_path, bench)
    assert row["floor s"] == pytest.approx(2 * own["floor_s"])
    assert row["ratio"] == pytest.approx(own["wall_s_total"] / row["floor s"])
    assert row["bench simd"] == "mpc.json: fma avx2"
    from ahmpc.tools.floor import SOLVER_PARTS

    assert SOLVER_PARTS == ("solver_ok", "solver_failed", "fallback", "extra_starts")
    solver = sum(own["split"]["wall_s"][p] for p in SOLVER_PARTS)
    assert row["solver / floor"] == pytest.approx(solver / row["floor s"])
    assert row["rest / floor"] == pytest.approx((own["wall_s_total"] - solver) / row["floor s"])
    assert row["solver / floor"] + row["rest / floor"] == pytest.approx(row["ratio"])
    assert row["stage simd"] == "avx2 fma"
    assert main([str(tmp_path), "--bench", str(bench)]) == 0
    assert f"Floors from the benchmarks in {bench}:" in capsys.readouterr().out
    assert path.read_text() == before
    with pytest.raises(SystemExit, match="no such benchmark folder"):
        main([str(tmp_path), "--bench", str(tmp_path / "missing")])


def test_an_interrupted_run_keeps_its_tally_for_the_run_that_completes_the_stage(tmp_path, machine):
    write_benches(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        with Timer(tmp_path, "stage"):
            TALLY.call(CART, 5)
            raise KeyboardInterrupt
    with Timer(tmp_path, "stage"):
        TALLY.call(CART, 1)
    t = json.loads(Records(tmp_path).timing("stage").read_text())
    assert t["calls"] == {CART: {"5": 1, "1": 1}}
    assert t["floor_s"] == pytest.approx((3.0 + 1.0) / 1e3)
    assert len(t["interrupted_runs"]) == 1 and "work" not in t["interrupted_runs"][0]


def _feeding_job(n: int) -> str:
    for N in range(1, n + 1):
        TALLY.step("cart_pendulum", N)
    with TALLY.part("refits"):
        time.sleep(0.01)
    return f"job {n}"


def test_the_pool_gathers_the_tallies_in_its_workers_and_sums_them(tmp_path):
    stored = {}
    with Timer(tmp_path, "stage"):
        results = run_pool(_feeding_job, [(1,), (2,), (3,)], 2, "feeding", on_done=stored.__setitem__)
    assert results == ["job 1", "job 2", "job 3"]  # the results as the jobs returned them
    assert stored == {0: "job 1", 1: "job 2", 2: "job 3"}
    t = json.loads(Records(tmp_path).timing("stage").read_text())
    assert t["steps"] == {"cart_pendulum": {"1": 3, "2": 2, "3": 1}}
    (pool,) = t["work"]["pools"]
    assert (pool["label"], pool["jobs"], pool["jobs_done"], pool["workers"]) == ("feeding", 3, 3, 2)
    assert t["work"]["pools"][0]["work"]["wall_s"]["refits"] >= 0.03
    assert pool["jobs_wall_s"] >= pool["work"]["wall_s"]["refits"]
    assert t["floor_s"] is None  # steps without MPC calls: not an MPC-bound stage


def test_the_mpc_and_the_env_feed_the_tally(cfg):
    from ahmpc.agents import FixedHorizon
    from ahmpc.envs.horizon import make_horizon_env
    from ahmpc.rollout.runner import closed_loop

    env = make_horizon_env(cfg, "cart_pendulum")
    TALLY.reset()
    steps = list(closed_loop(env, FixedHorizon(4), seeds=[3], steps=6))
    work = TALLY.snapshot()["own"]
    kind = f"cart_pendulum/{cfg.mpc.cart_pendulum.solver}/vm"
    assert work["steps"] == {"cart_pendulum": {"4": len(steps)}}
    assert work["calls"] == {kind: {"4": len(steps)}}
    runs = sum(s.record.starts_tried + s.record.fallback_used for s in steps)  # every start and fallback
    assert work["solves"] == {kind: {"4": runs}}
    assert work["wall_s"]["solver_ok"] + work["wall_s"]["solver_failed"] > 0
    assert work["wall_s"]["solver_ok"] + work["wall_s"]["solver_failed"] <= sum(s.record.solve_time_s for s in steps)


@pytest.mark.parametrize("bench_simd, found", [(["avx2"], True), (["avx2", "avx512f"], False), (None, False)])
def test_a_benchmark_counts_only_on_the_stages_machine_kind(tmp_path, machine, bench_simd, found):
    """One CPU model name covers machines with and without AVX-512: the SIMD extensions must match
    too (a benchmark that did not record them matches no stage that did)."""
    write_benches(tmp_path, cpu_simd=bench_simd)
    t = hand_made_stage(tmp_path)
    if found:
        assert t["floor_s"] == pytest.approx(3.5) and t["floor_basis"]["cpu_simd"] == SIMD
    else:
        assert t["floor_s"] is None and t["ratio"] is None
        assert f"measured on '{KIND}' with avx2 in" in t["floor_reason"]
        assert ("avx2 avx512f" if bench_simd else "SIMD not recorded") in t["floor_reason"]


def test_benchmarks_in_subfolders_are_found_by_path(tmp_path, machine):
    write_benches(tmp_path, cpu_simd=["avx2", "avx512f"])  # another machine of the same name
    write_benches(tmp_path, folder="kind_a_avx2")
    t = hand_made_stage(tmp_path)
    assert t["floor_s"] == pytest.approx(3.5)
    assert t["floor_basis"]["benchmarks"] == {CART: "kind_a_avx2/mpc.json", "cart_pendulum/sbx": "kind_a_avx2/sac.json"}
