"""Horizon policies behind one interface: fixed horizons and the learned SAC policy.

A policy maps the horizon env's observation to a horizon ``N``; every policy goes
through the same closed loop (:func:`ahmpc.evaluation.runner.closed_loop`) on the same test set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ahmpc.envs.horizon import action_to_horizon


class HorizonPolicy(Protocol):
    name: str

    def horizon(self, obs: np.ndarray) -> int:
        """Horizon to use at observation ``obs``."""
        ...


@dataclass(frozen=True)
class FixedHorizon:
    """The standard MPC: the same horizon at every step."""

    N: int

    @property
    def name(self) -> str:
        return f"N={self.N}"

    def horizon(self, obs: np.ndarray) -> int:
        return self.N


@dataclass
class SACHorizon:
    """A trained SB3 policy, deterministic (``sigma = 0``) as in the paper's evaluation."""

    model: Any  # stable_baselines3.SAC
    horizon_max: int
    name: str = "RL"

    def horizon(self, obs: np.ndarray) -> int:
        action, _ = self.model.predict(obs, deterministic=True)
        return action_to_horizon(action, self.horizon_max)
