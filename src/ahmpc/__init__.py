"""ahmpc: learning the prediction horizon of a nonlinear MPC with reinforcement learning.

Layout: ``config`` (params.yaml), ``systems`` (dynamics and costs, written once),
``envs`` (gymnasium plants and the horizon-choosing env), ``mpc`` (OCP per horizon,
solver cache, solve records), ``value_function`` (quadratic terminal cost learner),
``agents`` (horizon policies), ``evaluation`` (rollouts, records, metrics, figures),
``logging.rerun`` (episode recordings), ``stages`` (DVC stage CLIs).
"""

__version__ = "0.1.0"
