"""Gymnasium environments: the two plants and the horizon-choosing closed loop.

Registered ids (on ``import ahmpc``, :mod:`ahmpc.registration`): ``ahmpc/CartPendulum-v0``,
``ahmpc/CollisionAvoidance-v0`` (plants) and ``ahmpc/CartPendulumHorizon-v0``,
``ahmpc/CollisionAvoidanceHorizon-v0`` (horizon envs).
Each factory takes an optional ``cfg`` (a :class:`ahmpc.config.Config`); without it
``params.yaml`` of the working directory is loaded.
"""

from __future__ import annotations

from ahmpc.config import Config, load_config
from ahmpc.envs.cart_pendulum import CartPendulumEnv
from ahmpc.envs.collision_avoidance import CollisionAvoidanceEnv
from ahmpc.envs.horizon import HorizonEnv, TerminalCost, action_to_horizon, horizon_cost, horizon_to_action
from ahmpc.envs.plant import PlantEnv, spec_to_json
from ahmpc.mpc import MPC, make_mpc


def make_plant(cfg: Config | None, system: str, render_mode: str | None = None) -> PlantEnv:
    cfg = cfg or load_config()
    if system == "cart_pendulum":
        return CartPendulumEnv(cfg.cart_pendulum, render_mode=render_mode)
    if system == "collision_avoidance":
        return CollisionAvoidanceEnv(cfg.collision_avoidance, cfg.mpc.horizon_max, render_mode=render_mode)
    raise ValueError(f"unknown system {system!r}; expected 'cart_pendulum' or 'collision_avoidance'")


def make_horizon_env(cfg: Config | None, system: str, mpc: MPC | None = None, terminal_cost: TerminalCost = None,
                     render_mode: str | None = None) -> HorizonEnv:
    """Horizon env of ``system``; ``mpc`` may be shared between envs (it is stateless).

    ``terminal_cost`` (``None``, a value function or a learner): see :class:`HorizonEnv`.
    """
    cfg = cfg or load_config()
    plant = make_plant(cfg, system, render_mode)
    return HorizonEnv(plant, mpc or make_mpc(cfg, system), getattr(cfg.horizon_policy, system), terminal_cost)


# entry points of the registered ids (ahmpc.registration)
def make_cart_pendulum(cfg: Config | None = None, render_mode: str | None = None) -> PlantEnv:
    return make_plant(cfg, "cart_pendulum", render_mode)


def make_collision_avoidance(cfg: Config | None = None, render_mode: str | None = None) -> PlantEnv:
    return make_plant(cfg, "collision_avoidance", render_mode)


def make_cart_pendulum_horizon(cfg: Config | None = None, **kwargs) -> HorizonEnv:
    return make_horizon_env(cfg, "cart_pendulum", **kwargs)


def make_collision_avoidance_horizon(cfg: Config | None = None, **kwargs) -> HorizonEnv:
    return make_horizon_env(cfg, "collision_avoidance", **kwargs)


__all__ = ["CartPendulumEnv", "CollisionAvoidanceEnv", "HorizonEnv", "PlantEnv", "action_to_horizon",
           "horizon_cost", "horizon_to_action", "make_horizon_env", "make_plant", "spec_to_json"]
