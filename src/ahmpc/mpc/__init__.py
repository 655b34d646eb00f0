"""Variable-horizon NMPC (docs/design.md §2): OCP construction, solver cache per N, solve records."""

from __future__ import annotations

from ahmpc.config import Config
from ahmpc.mpc.compiled import CompileError
from ahmpc.mpc.controller import MPC, SolveRecord, WarmStart
from ahmpc.mpc.ocp import OCP, build_ocp


def make_mpc(cfg: Config, system: str) -> MPC:
    """The variable-horizon MPC of ``system`` with the settings of ``cfg``.

    With ``jit`` its compiled libraries are checked here (:meth:`MPC.check_libraries`): a
    missing compiler or library raises :class:`CompileError` before any episode starts.
    """
    from ahmpc.systems import make_model

    mpc = MPC(make_model(cfg, system), getattr(cfg.mpc, system), cfg.mpc.gamma, cfg.mpc.horizon_max)
    mpc.check_libraries()
    return mpc


__all__ = ["CompileError", "MPC", "OCP", "SolveRecord", "WarmStart", "build_ocp", "make_mpc"]
