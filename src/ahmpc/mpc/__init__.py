"""Variable-horizon NMPC (docs/design.md §2): OCP construction, solver cache per N, solve records."""

from __future__ import annotations

from collections import OrderedDict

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


SHARED_MPCS = 4  # configurations whose MPC a process keeps (each holds the solvers it has built)
_shared: OrderedDict[str, MPC] = OrderedDict()


def shared_mpc(cfg: Config, system: str) -> MPC:
    """:func:`make_mpc`, built once per process for each configuration of ``system`` and then
    shared: the MPC is stateless (what a closed loop carries from step to step lives in its
    env), so the jobs a pool worker runs one after another reuse the horizons' NLPs and loaded
    solvers instead of building them again. The configuration is everything :func:`make_mpc`
    reads (the system's section, its ``mpc`` section, ``gamma``, ``horizon_max``); the
    ``SHARED_MPCS`` most recently used are kept.
    """
    key = repr((system, getattr(cfg, system), getattr(cfg.mpc, system), cfg.mpc.gamma, cfg.mpc.horizon_max))
    mpc = _shared.pop(key, None)
    _shared[key] = mpc = make_mpc(cfg, system) if mpc is None else mpc
    while len(_shared) > SHARED_MPCS:
        _shared.popitem(last=False)
    return mpc


__all__ = ["CompileError", "MPC", "OCP", "SolveRecord", "WarmStart", "build_ocp", "make_mpc", "shared_mpc"]
