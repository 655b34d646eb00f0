"""Where the benchmarks of a machine kind live: ``reports/bench/<kind>/<name>.json``.

A kind is the CPU model name and the widest SIMD extension that moves floating-point results
(:func:`ahmpc.runtime.timing.cpu_info`), e.g. ``amd_epyc_avx2`` or ``intel_xeon_avx512``. A
stage's floor matches a benchmark by the ``machine`` fields inside the file, not by its folder;
the folder keeps one kind's benchmarks together and apart from the others'.
"""

from __future__ import annotations

import re
from pathlib import Path

BENCH_DIR = Path("reports/bench")


def kind(cpu_model: str | None, cpu_simd: list[str]) -> str:
    """``<model>_<simd>``: the model name lower-cased without trademarks or the word
    "processor", and ``avx512``, ``avx2`` or ``nosimd``."""
    model = re.sub(r"\((r|tm)\)|\b(processor|cpu)\b", " ", (cpu_model or "unknown cpu").lower())
    model = re.sub(r"[^a-z0-9]+", "_", model).strip("_") or "unknown"
    simd = "avx512" if "avx512f" in cpu_simd else "avx2" if "avx2" in cpu_simd else "nosimd"
    return f"{model}_{simd}"


def default_path(name: str) -> Path:
    """``reports/bench/<this machine's kind>/<name>.json``."""
    from ahmpc.runtime.timing import cpu_info

    return BENCH_DIR / kind(*cpu_info()) / f"{name}.json"
