"""Gymnasium registration of the four environments, run on ``import ahmpc``.

Entry points are strings (``"ahmpc.envs:..."``, ``"ahmpc.envs.horizon:..."``), so registering
imports neither CasADi nor the MPC; ``gym.make`` imports the module on first use (a plant
without the MPC). Ids:

* ``ahmpc/CartPendulum-v0``, ``ahmpc/CollisionAvoidance-v0``: the plants;
* ``ahmpc/CartPendulumHorizon-v0``, ``ahmpc/CollisionAvoidanceHorizon-v0``: the horizon envs.

Keyword arguments of ``gym.make`` go to the factories (:func:`ahmpc.envs.make_plant`,
:func:`ahmpc.envs.horizon.make_horizon_env`): ``cfg``, ``render_mode`` and, for the horizon envs,
``mpc`` and ``terminal_cost``.
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "ahmpc/CartPendulum-v0": "ahmpc.envs:make_cart_pendulum",
    "ahmpc/CollisionAvoidance-v0": "ahmpc.envs:make_collision_avoidance",
    "ahmpc/CartPendulumHorizon-v0": "ahmpc.envs.horizon:make_cart_pendulum_horizon",
    "ahmpc/CollisionAvoidanceHorizon-v0": "ahmpc.envs.horizon:make_collision_avoidance_horizon",
}


def register() -> None:
    """Register every id once (a second call, e.g. after a module reload, does nothing)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            # the factories validate their arguments; gymnasium's passive checker would only
            # repeat the checks that tests/test_envs.py runs with check_env
            gym.register(env_id, entry_point=entry_point, disable_env_checker=True)


register()
