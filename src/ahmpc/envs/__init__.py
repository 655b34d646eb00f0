"""Gymnasium environments: the two plants here, the horizon-choosing closed loop in
:mod:`ahmpc.envs.horizon` (the plants import without the MPC).

Registered ids (on ``import ahmpc``, :mod:`ahmpc.registration`): ``ahmpc/CartPendulum-v0``,
``ahmpc/CollisionAvoidance-v0`` (plants, :func:`make_plant`) and ``ahmpc/CartPendulumHorizon-v0``,
``ahmpc/CollisionAvoidanceHorizon-v0`` (horizon envs, :func:`ahmpc.envs.horizon.make_horizon_env`).
Each factory takes an optional ``cfg`` (a :class:`ahmpc.config.Config`); without it
``params.yaml`` of the working directory is loaded.
"""

from __future__ import annotations

from ahmpc.config import Config, load_config
from ahmpc.envs.cart_pendulum import CartPendulumEnv
from ahmpc.envs.collision_avoidance import CollisionAvoidanceEnv
from ahmpc.envs.plant import PlantEnv, spec_to_json


def make_plant(cfg: Config | None, system: str, render_mode: str | None = None) -> PlantEnv:
    cfg = cfg or load_config()
    if system == "cart_pendulum":
        return CartPendulumEnv(cfg.cart_pendulum, render_mode=render_mode)
    if system == "collision_avoidance":
        return CollisionAvoidanceEnv(cfg.collision_avoidance, cfg.mpc.horizon_max, render_mode=render_mode)
    raise ValueError(f"unknown system {system!r}; expected 'cart_pendulum' or 'collision_avoidance'")


# entry points of the registered plant ids (ahmpc.registration)
def make_cart_pendulum(cfg: Config | None = None, render_mode: str | None = None) -> PlantEnv:
    return make_plant(cfg, "cart_pendulum", render_mode)


def make_collision_avoidance(cfg: Config | None = None, render_mode: str | None = None) -> PlantEnv:
    return make_plant(cfg, "collision_avoidance", render_mode)


__all__ = ["CartPendulumEnv", "CollisionAvoidanceEnv", "PlantEnv", "make_plant", "spec_to_json"]
