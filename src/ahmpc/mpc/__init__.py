"""Variable-horizon NMPC (SPEC 2): OCP construction, solver cache per N, solve records."""

from ahmpc.mpc.controller import MPC, SolveRecord, WarmStart
from ahmpc.mpc.ocp import OCP, build_ocp

__all__ = ["MPC", "OCP", "SolveRecord", "WarmStart", "build_ocp"]
