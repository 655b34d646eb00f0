"""Thread pinning has one place, ``ahmpc.pin_threads``: one BLAS/OpenMP/torch thread per process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import ahmpc
from ahmpc.stages.common import run_pool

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
