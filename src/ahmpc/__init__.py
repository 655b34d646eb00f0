"""ahmpc: learning the prediction horizon of a nonlinear MPC with reinforcement learning.

Layout: ``config`` (params.yaml), ``systems`` (dynamics and costs, written once),
``envs`` (gymnasium plants and the horizon-choosing env), ``mpc`` (OCP per horizon,
solver cache, solve records), ``value_function`` (quadratic terminal cost learner),
``agents`` (horizon policies), ``evaluation`` (rollouts, records, metrics, figures),
``logging.rerun`` (episode recordings), ``stages`` (DVC stage CLIs), ``tools`` (benchmark,
quick profile, record comparison, compile cache).

Thread pinning and the SIMD level of the numerical libraries live here and only here:
:func:`pin_threads`, :func:`pin_simd`.
"""

__version__ = "0.1.0"

import os as _os
import sys as _sys

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

# The libraries that pick their kernels by the CPU at run time, held at AVX2/FMA: a machine with
# AVX-512 then rounds as one without it (docs/evidence/machine_spread.md). XLA (SAC's sbx
# backend) is held by its own flag (ahmpc.agents.sac).
SIMD_VARS = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # numpy's AVX-512 loops (sin, cos, exp, log, ...)
    "OPENBLAS_CORETYPE": "Haswell",  # OpenBLAS (numpy's, scipy's, CasADi's): its AVX2 kernels
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's kernels
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # oneDNN (torch)
}
SIMD_LEVEL = ("avx2", "fma")  # the CPU flags the pinned kernels need


def pin_threads(force: bool = False) -> None:
    """One BLAS/OpenMP/torch thread per process (on a small shared machine the default thread
    pools made cvxpy fits and SAC updates tens of times slower).

    Sets the thread variables (kept if the user set them, unless ``force``) before numpy and
    torch load their thread pools, and pins torch if it is already loaded. Runs on
    ``import ahmpc`` (the first import of every entry point); pool workers and Ray tasks call
    it with ``force=True`` (``ahmpc.runtime.signals``), Ray tasks also get the variables in
    their environment before any import.
    """
    for var in THREAD_VARS:
        if force:
            _os.environ[var] = "1"
        else:
            _os.environ.setdefault(var, "1")
    torch = _sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(int(_os.environ["OMP_NUM_THREADS"]))


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as f:
            return set(next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), []))
    except OSError:  # not Linux
        return set()


def pin_simd() -> bool:
    """Hold numpy, OpenBLAS, torch and oneDNN at AVX2/FMA kernels (:data:`SIMD_VARS`; a variable
    the user set is kept), on a CPU that has both: the records then do not depend on whether the
    machine also has AVX-512. Effective for a library not yet loaded (``import ahmpc`` comes
    first in every entry point; pool workers inherit the variables). Returns whether it pinned:
    not on a CPU without AVX2 and FMA, where those kernels cannot run.
    """
    if not set(SIMD_LEVEL) <= _cpu_flags():
        return False
    for var, value in SIMD_VARS.items():
        _os.environ.setdefault(var, value)
    return True


pin_threads()
pin_simd()

from ahmpc import registration as _registration  # noqa: E402,F401  (gym ids; cheap: no casadi)
