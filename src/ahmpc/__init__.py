"""ahmpc: learning the prediction horizon of a nonlinear MPC with reinforcement learning.

Layout: ``config`` (params.yaml), ``systems`` (dynamics and costs, written once),
``envs`` (gymnasium plants and the horizon-choosing env), ``mpc`` (OCP per horizon,
solver cache, solve records), ``value_function`` (quadratic terminal cost learner),
``agents`` (horizon policies), ``evaluation`` (rollouts, records, metrics, figures),
``logging.rerun`` (episode recordings), ``stages`` (DVC stage CLIs).
"""

__version__ = "0.1.0"

import os as _os

# One BLAS/OpenMP thread per process unless the user says otherwise: on a small shared
# machine the default thread pools made cvxpy fits and SAC updates tens of times slower.
# Set here, before numpy/torch load their thread pools (ahmpc is imported first).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

from ahmpc import registration as _registration  # noqa: E402,F401  (gym ids; cheap: no casadi)
