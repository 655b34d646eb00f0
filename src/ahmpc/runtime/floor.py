"""A stage's floor: the time its MPC solves and SAC gradient steps take at the benchmark's median.

:func:`stage_report` turns the tallies of a stage's runs (:mod:`ahmpc.tally`) into what its
timing file (:class:`ahmpc.runtime.timing.Timer`) holds besides the wall time:

* ``steps``, ``calls`` and ``solves`` by horizon, ``gradient_steps``;
* ``split``: where the wall and CPU time went (:data:`ahmpc.tally.PARTS`, the rest of the
  jobs' time ``other_in_jobs`` and, for the wall, ``outside_jobs``: the stage process's own work,
  workers waiting for the last job, pool start-up);
* ``floor_s``: every MPC call, one start each, at the median solve time of its horizon in the
  benchmark of its solver kind (``python -m ahmpc.tools.bench``: ``reports/bench/mpc*.json``, fixed
  horizons, linear in ``N`` between the measured horizons), plus every SAC gradient step at the
  benchmark's median gradient step of its backend (``python -m ahmpc.tools.bench_sac``:
  ``reports/bench/sac*.json``), each pool's sum divided by its workers; ``ratio`` = wall / floor.

The benchmark must come from the machine kind the stage ran on: the same CPU model name and the
same SIMD extensions (the benchmark's ``machine.cpu_model`` and ``machine.cpu_simd``, the timing
file's ``cpu_model`` and ``cpu_simd``; one model name covers machines with and without AVX-512,
whose solves differ in speed), and from the same primary solver and NLP evaluation (compiled or
CasADi's VM). Benchmarks are looked for in the folder and its subfolders, the first match by
path. If none matches, or a horizon lies outside the measured ones, ``floor_s`` is ``None`` and
``floor_reason`` says why. :func:`table` prints the stages side by side
(``python -m ahmpc.tools.floor``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ahmpc.tally import COUNTS, PARTS, add, empty, total

FLOOR_BASIS = ("every MPC call at the median solve time (median_ms) of its system, solver and horizon in "
               "the fixed-horizon rows of the benchmark (linear in N between measured horizons), every SAC "
               "gradient step at the benchmark's median gradient step (what=train) of its system and backend; "
               "each pool's sum divided by its workers (min(workers, jobs))")


class NoFloor(Exception):
    """Why a floor cannot be given (the message goes to ``floor_reason``)."""


def _benchmarks(bench_dir: Path, pattern: str) -> list[tuple[str, dict[str, Any]]]:
    """``(path relative to bench_dir, contents)`` of every benchmark file matching ``pattern`` in
    ``bench_dir`` and its subfolders, by path."""
    out = []
    for path in sorted(Path(bench_dir).rglob(pattern)):
        try:
            out.append((path.relative_to(bench_dir).as_posix(), json.loads(path.read_text())))
        except (OSError, ValueError):
            continue
    return out


def _machine(bench: dict[str, Any]) -> str:
    m = bench.get("machine", {})
    simd = " ".join(m.get("cpu_simd") or []) or "SIMD not recorded"
    return f"{m.get('cpu_model') or 'CPU not recorded'}, {simd}"


def _kinds(benches: list[tuple[str, dict]]) -> str:
    return ", ".join(f"{name} ({_machine(b)})" for name, b in benches) or "none"


def same_machine(bench: dict[str, Any], cpu_model: str | None, cpu_simd: list[str] | None) -> bool:
    """Whether ``bench`` was measured on the machine kind of a stage that ran on ``cpu_model`` with
    the SIMD extensions ``cpu_simd`` (``None``: not recorded, the model name alone decides)."""
    m = bench.get("machine", {})
    if cpu_model is None or m.get("cpu_model") != cpu_model:
        return False
    return cpu_simd is None or sorted(m.get("cpu_simd") or []) == sorted(cpu_simd)


def _where(cpu_model: str | None, cpu_simd: list[str] | None) -> str:
    return f"{cpu_model!r}" + (f" with {' '.join(sorted(cpu_simd)) or 'no SIMD extension listed'}" if cpu_simd is not None else "")


def mpc_medians(bench_dir: Path, kind: str, cpu_model: str | None,
                cpu_simd: list[str] | None = None) -> tuple[str, dict[int, float]]:
    """The benchmark file for solver kind ``kind`` (``<system>/<solver>/<jit|vm>``) measured on the
    machine kind ``cpu_model`` with ``cpu_simd`` (:func:`same_machine`), and its median ms per
    fixed horizon; the first such file by path."""
    system, solver, evaluation = kind.split("/")
    benches = _benchmarks(bench_dir, "mpc*.json")
    for name, bench in benches:
        settings = bench.get("settings", {}).get("solvers", {}).get(system, {})
        if (not same_machine(bench, cpu_model, cpu_simd)
                or settings.get("solver") != solver or bool(settings.get("jit")) != (evaluation == "jit")):
            continue
        medians = {int(r["N"]): float(r["median_ms"]) for r in bench.get("rows", [])
                   if r.get("system") == system and r.get("mode") == "fixed" and r.get("median_ms") is not None}
        if medians:
            return name, medians
    raise NoFloor(f"no MPC benchmark of {solver} ({evaluation}) for {system} measured on {_where(cpu_model, cpu_simd)} in "
                  f"{bench_dir} (found: {_kinds(benches)}); run `python -m ahmpc.tools.bench` on this machine kind")


def sac_median(bench_dir: Path, key: str, cpu_model: str | None,
               cpu_simd: list[str] | None = None) -> tuple[str, float]:
    """The SAC benchmark for ``key`` (``<system>/<backend>``) on the machine kind ``cpu_model`` with
    ``cpu_simd``: file, median ms of a gradient step."""
    system, backend = key.split("/")
    benches = _benchmarks(bench_dir, "sac*.json")
    for name, bench in benches:
        if not same_machine(bench, cpu_model, cpu_simd):
            continue
        for r in bench.get("rows", []):
            if (r.get("system"), r.get("candidate"), r.get("what")) == (system, backend, "train"):
                return name, float(r["median_ms"])
    raise NoFloor(f"no SAC gradient-step benchmark of {backend} for {system} measured on {_where(cpu_model, cpu_simd)} in "
                  f"{bench_dir} (found: {_kinds(benches)}); run `python -m ahmpc.tools.bench_sac` on this machine kind")


def interpolate(medians: dict[int, float], N: int, where: str) -> float:
    """The median at ``N``: measured, or linear between the nearest measured horizons."""
    Ns = sorted(medians)
    if not Ns[0] <= N <= Ns[-1]:
        raise NoFloor(f"horizon {N} of {where} lies outside the measured horizons {Ns[0]}..{Ns[-1]}")
    return float(np.interp(N, Ns, [medians[n] for n in Ns]))


def work_floor(work: dict[str, Any], bench_dir: Path, cpu_model: str | None, used: dict[str, str],
               cpu_simd: list[str] | None = None) -> float:
    """Seconds of ``work`` (one tally) at the benchmarks' medians; ``used`` collects the files read."""
    seconds = 0.0
    for kind, by_n in work["calls"].items():
        name, medians = mpc_medians(bench_dir, kind, cpu_model, cpu_simd)
        used[kind] = name
        seconds += sum(n * interpolate(medians, int(N), f"{kind} ({name})") for N, n in by_n.items()) / 1e3
    for key, n in work["gradient_steps"].items():
        name, median = sac_median(bench_dir, key, cpu_model, cpu_simd)
        used[key] = name
        seconds += n * median / 1e3
    return seconds


def merge_runs(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The tallies (:meth:`ahmpc.tally.Tally.snapshot`) of several runs of one stage as one."""
    own, pools = empty(), []
    for run in runs:
        add(own, run.get("own", {}))
        pools += run.get("pools", [])
    return {"own": own, "pools": pools}


def stage_report(work: dict[str, Any], wall_s: float, cpu_s: float, bench_dir: Path,
                 cpu_model: str | None, cpu_simd: list[str] | None = None) -> dict[str, Any]:
    """The counts, split, floor and ratio of a stage that took ``wall_s`` (all its runs) and whose
    own process used ``cpu_s``, from its merged tally ``work`` (:func:`merge_runs`), on the machine
    kind ``cpu_model`` with ``cpu_simd``."""
    everything = empty()
    add(everything, work["own"])
    for pool in work["pools"]:
        add(everything, pool["work"])
    workers = max([p["workers"] for p in work["pools"]], default=1)
    jobs_wall = sum((p["jobs_wall_s"] for p in work["pools"]), 0.0)
    jobs_cpu = sum((p["jobs_cpu_s"] for p in work["pools"]), 0.0)
    in_pools = {clock: sum(sum(p["work"][clock].values()) for p in work["pools"]) for clock in ("wall_s", "cpu_s")}
    wall_split = {part: everything["wall_s"][part] / workers for part in PARTS}
    wall_split["other_in_jobs"] = (jobs_wall - in_pools["wall_s"]) / workers
    wall_split["outside_jobs"] = wall_s - sum(wall_split.values())
    cpu_split = dict(everything["cpu_s"])
    cpu_split["other_in_jobs"] = jobs_cpu - in_pools["cpu_s"]
    cpu_split["stage_process"] = cpu_s - sum(work["own"]["cpu_s"].values())
    out: dict[str, Any] = {c: everything[c] for c in COUNTS}
    out["gradient_steps"] = everything["gradient_steps"]
    out["workers"] = workers
    out["split"] = {"wall_s": wall_split, "cpu_s": cpu_split,
                    "note": "wall: each part summed over the workers and divided by the workers (the parts add "
                            "up to the stage's wall_s_total); cpu: CPU seconds summed over all processes"}
    used: dict[str, str] = {}
    floor, reason = None, None
    if not total(everything["calls"]) and not everything["gradient_steps"]:
        reason = "no MPC calls and no SAC gradient steps: not an MPC-bound stage"
    else:
        try:
            floor = work_floor(work["own"], bench_dir, cpu_model, used, cpu_simd)
            floor += sum(work_floor(p["work"], bench_dir, cpu_model, used, cpu_simd) / p["workers"] for p in work["pools"])
        except NoFloor as exc:
            floor, reason = None, str(exc)
    out.update(floor_s=floor, ratio=wall_s / floor if floor else None, floor_reason=reason,
               floor_basis={"rule": FLOOR_BASIS, "benchmarks": dict(sorted(used.items())), "cpu_model": cpu_model,
                            "cpu_simd": cpu_simd})
    return out


COLUMNS = ("stage", "wall s", "floor s", "ratio", "steps", "calls", "solves", "grad steps",
           *(f"{p} s" for p in PARTS), "other in jobs s", "outside jobs s")
CPU_COLUMNS = ("stage", "cpu s", *(f"{p} cpu s" for p in PARTS), "other in jobs cpu s", "stage process cpu s")


def rows(root: Path) -> list[dict[str, Any]]:
    """One row per timing file under ``root`` (:data:`COLUMNS`, read by
    :func:`ahmpc.rollout.records.load_timings`); stages without counts show their wall time only."""
    from ahmpc.rollout.records import load_timings

    out = []
    for timing in load_timings(root):
        t = timing["data"]
        split, cpu = t.get("split", {}).get("wall_s", {}), t.get("split", {}).get("cpu_s", {})
        row = {"stage": timing["stage"], "wall s": timing["wall_s"], "floor s": timing["floor_s"],
               "ratio": timing["ratio"],
               "steps": total(t["steps"]) if "steps" in t else None,
               "calls": total(t["calls"]) if "calls" in t else None,
               "solves": total(t["solves"]) if "solves" in t else None,
               "grad steps": sum(t["gradient_steps"].values()) if "gradient_steps" in t else None,
               "reason": t.get("floor_reason")}
        row.update({f"{p} s": split.get(p) for p in PARTS})
        row.update({"other in jobs s": split.get("other_in_jobs"), "outside jobs s": split.get("outside_jobs")})
        row.update({f"{p} cpu s": cpu.get(p) for p in PARTS})
        row.update({"other in jobs cpu s": cpu.get("other_in_jobs"), "stage process cpu s": cpu.get("stage_process"),
                    "cpu s": sum(cpu.values()) if cpu else None})
        out.append(row)
    return out


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.2f}" if abs(value) < 100 else f"{value:.0f}"
    return str(value)


def markdown_table(found: list[dict[str, Any]], columns: tuple[str, ...]) -> list[str]:
    lines = ["| " + " | ".join(columns) + " |", "| --- |" + " ---: |" * (len(columns) - 1)]
    return lines + ["| " + " | ".join(_cell(r[c]) for c in columns) + " |" for r in found]


def table(root: Path) -> str:
    """The rows of :func:`rows` as Markdown tables (wall time, floor, counts and the wall split;
    the CPU split of the stages that have one), then why an MPC-bound stage has no floor."""
    found = rows(root)
    lines = markdown_table(found, COLUMNS)
    with_cpu = [r for r in found if r["cpu s"] is not None]
    if with_cpu:
        lines += ["", "CPU seconds, summed over all processes:", ""] + markdown_table(with_cpu, CPU_COLUMNS)
    notes = [f"- {r['stage']}: no floor: {r['reason']}" for r in found
             if r["floor s"] is None and r["reason"] and r["calls"]]
    return "\n".join(lines + ([""] + notes if notes else []))
