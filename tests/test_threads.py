"""Thread pinning has one place, ``ahmpc.pin_threads``: one BLAS/OpenMP/torch thread per process;
so has the SIMD level of the numerical libraries, ``ahmpc.pin_simd``: AVX2/FMA on every CPU that has them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import ahmpc
from ahmpc.runtime.pool import run_pool

SRC = Path(__file__).resolve().parents[1] / "src"


def _threads() -> tuple[dict, int]:
    import torch

    return {v: os.environ.get(v) for v in ahmpc.THREAD_VARS}, torch.get_num_threads()


def test_import_ahmpc_pins_threads_before_numpy_and_torch_load():
    env = {k: v for k, v in os.environ.items() if k not in ahmpc.THREAD_VARS}
    env["PYTHONPATH"] = str(SRC)
    code = "import ahmpc, numpy, torch, os; print(torch.get_num_threads(), os.environ['OMP_NUM_THREADS'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["1", "1"]
    # a user's setting is kept in the stage process
    env.update({v: "2" for v in ahmpc.THREAD_VARS})
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["2", "2"]


_SIMD_PROBE = """
import ahmpc, numpy, threadpoolctl, torch
from numpy._core._multiarray_umath import __cpu_features__ as f
blas = sorted({i.get("architecture") for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas"})
print(",".join(blas), [k for k in ("X86_V4", "AVX512_ICL", "AVX512_SPR") if f.get(k)], torch.backends.cpu.get_cpu_capability())
"""


@pytest.mark.skipif(not set(ahmpc.SIMD_LEVEL) <= ahmpc._cpu_flags(), reason="no AVX2/FMA CPU")
def test_import_ahmpc_holds_the_libraries_at_avx2_kernels_on_any_cpu():
    """On a CPU with AVX-512 too, numpy's AVX-512 loops are off, OpenBLAS runs its Haswell (AVX2)
    kernels and torch its AVX2 ones: the kernels, and so the rounding, of a CPU without AVX-512.
    A variable the user set is kept."""
    env = {k: v for k, v in os.environ.items() if k not in ahmpc.SIMD_VARS}
    env["PYTHONPATH"] = str(SRC)
    out = subprocess.run([sys.executable, "-c", _SIMD_PROBE], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split(maxsplit=1)[0] == "Haswell" and out.split(maxsplit=1)[1].strip() == "[] AVX2", out
    # on a CPU without AVX-512 numpy has no such loops to turn off: that numpy was told to is
    # what shows the pin there
    code = "import ahmpc, numpy, os; print(os.environ.get('NPY_DISABLE_CPU_FEATURES'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip() == ahmpc.SIMD_VARS["NPY_DISABLE_CPU_FEATURES"], out
    env["OPENBLAS_CORETYPE"] = "Sandybridge"  # AVX kernels: any AVX2 CPU runs them
    out = subprocess.run([sys.executable, "-c", _SIMD_PROBE], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split(maxsplit=1)[0] == "Sandybridge", out


def test_xla_is_held_at_avx2_with_one_thread():
    from ahmpc.agents.sac import _SINGLE_THREAD_XLA

    assert "--xla_cpu_max_isa=AVX2" in _SINGLE_THREAD_XLA.split() and "intra_op_parallelism_threads=1" in _SINGLE_THREAD_XLA


def test_pool_workers_run_one_thread_whatever_the_parent_uses():
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)  # the parent uses two; forked workers inherit it unless pinned
    try:
        results = run_pool(_threads, [(), ()], 2, "threads")
    finally:
        torch.set_num_threads(before)
    for env, n in results:
        assert n == 1
        assert set(env.values()) == {"1"}


AFTER_JAX = """
import sys
from ahmpc.runtime.pool import run_pool


def job(x):
    inherited = "jax" in sys.modules  # a forked worker has the parent's JAX, threads and locks
    import jax
    return inherited, float(jax.jit(lambda v: v * 2.0)(x))


if __name__ == "__main__":
    import jax
    print("parent", float(jax.jit(lambda v: v + 1.0)(1.0)))  # JAX's thread pools run in the stage process
    (first,) = run_pool(job, [(1.0,)], 1, "one job")  # a fresh worker's first job: did JAX come with it?
    print("fresh worker has jax:", first[0])
    print("jobs", [y for _, y in run_pool(job, [(1.0,), (2.0,), (3.0,)], 2, "after jax")])
"""


def test_a_pool_after_jax_in_the_stage_process_spawns_clean_workers(tmp_path):
    """A stage that starts JAX before its pool (loading an sbx model does) gets workers that
    hold none of it: they are spawned, so none inherits the threads' locks that deadlocked
    forked workers in their first JAX compile, and every job compiles and runs."""
    script = tmp_path / "after_jax.py"
    script.write_text(AFTER_JAX)
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True,
                         timeout=120)  # forked, the workers hang here (seen)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    assert "parent 2.0" in lines
    assert "fresh worker has jax: False" in lines
    assert "jobs [2.0, 4.0, 6.0]" in lines
