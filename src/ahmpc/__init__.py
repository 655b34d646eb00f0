"""ahmpc: learning the prediction horizon of a nonlinear MPC with reinforcement learning.

Layout: ``config`` (params.yaml), ``systems`` (dynamics and costs, written once),
``envs`` (gymnasium plants and the horizon-choosing env), ``mpc`` (OCP per horizon,
solver cache, solve records), ``value_function`` (quadratic terminal cost learner),
``agents`` (horizon policies), ``evaluation`` (rollouts, records, metrics, figures),
``logging.rerun`` (episode recordings), ``stages`` (DVC stage CLIs), ``tools`` (benchmark,
quick profile, record comparison, compile cache).

Thread pinning lives here and only here: :func:`pin_threads`.
"""

__version__ = "0.1.0"

import os as _os
import sys as _sys

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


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


pin_threads()

from ahmpc import registration as _registration  # noqa: E402,F401  (gym ids; cheap: no casadi)
