"""Multi-start of the MPC (``SolverConfig.starts``, ``starts_mode``; docs/design_choices.md).

After the warm-started solve, the system's own guesses (``SystemModel.initial_guesses``) and a
cold start are solved, at every step (``starts_mode: always``) or only after a failed or
stalled solve (``stall``, :func:`stalled`); the successful solution with the lowest objective
is used, and the record's time counts every start.
"""

from __future__ import annotations

import numpy as np

from ahmpc.config import SolverConfig
from ahmpc.mpc.ocp import OCP
from ahmpc.systems.base import SystemModel


def stalled(model: SystemModel, cfg: SolverConfig, w: np.ndarray, ocp: OCP) -> bool:
    """The stall test of ``starts_mode: stall``: the solution's first input makes no progress,
    i.e. its components ``SystemModel.stall_inputs`` (all if empty; the unicycle: its speed)
    are within ``stall_tol`` of 0 relative to the larger magnitude of their bounds (the
    vehicle stands still in front of an obstacle, a local minimum the warm start keeps
    returning to)."""
    idx = list(model.stall_inputs) or list(range(model.nu))
    scale = np.maximum(np.abs(model.u_lb), np.abs(model.u_ub))[idx]
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    return bool(np.all(np.abs(w[ocp.idx_u[0]][idx]) <= cfg.stall_tol * scale))


def extra_starts(model: SystemModel, ocp: OCP, x0: np.ndarray, P_stage: np.ndarray, cold: np.ndarray,
                 warm_started: bool) -> list[tuple[str, np.ndarray]]:
    """The initial guesses tried after the warm start, in order: the system's own
    (``SystemModel.initial_guesses``, e.g. the unicycle's detours left and right of the
    blocking obstacle), then the cold start (left out when the first solve was cold)."""
    guesses = []
    if model.initial_guesses is not None:
        for name, X, U in model.initial_guesses(x0, P_stage, ocp.N):
            w = cold.copy()
            w[ocp.idx_x] = X
            w[ocp.idx_x[0]] = x0
            w[ocp.idx_u] = np.clip(U, model.u_lb, model.u_ub)
            guesses.append((name, w))
    if warm_started:
        guesses.append(("cold", cold))
    return guesses
