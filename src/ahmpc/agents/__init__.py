"""Horizon policies behind one interface: fixed horizons here, the learned SAC policy in :mod:`ahmpc.agents.sac`.

A policy maps the horizon env's observation to a horizon ``N``; every policy goes
through the same closed loop (:func:`ahmpc.rollout.runner.closed_loop`) on the same test set.
The SAC policy (build, save, load, act) lives in :mod:`ahmpc.agents.sac`, imported only by what
learns or runs it, so the fixed-horizon stages do not depend on the learner's code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["HorizonPolicy", "FixedHorizon"]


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
