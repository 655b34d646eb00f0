"""System models (dynamics, costs, constraints), each written once for plant and MPC."""

from __future__ import annotations

from ahmpc.config import Config
from ahmpc.systems import cart_pendulum, collision_avoidance
from ahmpc.systems.base import SystemModel, rk4


def make_model(cfg: Config, system: str) -> SystemModel:
    """The :class:`SystemModel` of ``system`` from the config."""
    if system == "cart_pendulum":
        return cart_pendulum.model(cfg.cart_pendulum)
    if system == "collision_avoidance":
        return collision_avoidance.model(cfg.collision_avoidance)
    raise ValueError(f"unknown system {system!r}; expected 'cart_pendulum' or 'collision_avoidance'")


__all__ = ["SystemModel", "make_model", "rk4"]
