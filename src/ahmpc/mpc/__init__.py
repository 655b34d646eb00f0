"""Variable-horizon NMPC (SPEC 2): OCP construction, solver cache per N, solve records."""

from __future__ import annotations

from ahmpc.config import Config
from ahmpc.mpc.controller import MPC, SolveRecord, WarmStart
from ahmpc.mpc.ocp import OCP, build_ocp


def make_mpc(cfg: Config, system: str) -> MPC:
    """The variable-horizon MPC of ``system`` with the settings of ``cfg``."""
    from ahmpc.systems import make_model

    return MPC(make_model(cfg, system), getattr(cfg.mpc, system), cfg.mpc.gamma, cfg.mpc.horizon_max)


__all__ = ["MPC", "OCP", "SolveRecord", "WarmStart", "build_ocp", "make_mpc"]
