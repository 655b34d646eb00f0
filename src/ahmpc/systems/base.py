"""What the MPC and the plant need to know about a system, written once.

A :class:`SystemModel` holds CasADi functions that work on symbols (to build the OCP)
and on numbers (for the plant and for cost bookkeeping). The plant integrates the same
continuous dynamics ``f`` more finely than the MPC model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np


def rk4(f: ca.Function, dt: float, substeps: int, name: str) -> ca.Function:
    """Discrete step ``F(x, u) = x(t + dt)`` of ``xdot = f(x, u)`` by ``substeps`` RK4 steps."""
    nx, nu = f.size1_in(0), f.size1_in(1)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    h = dt / substeps
    xk = x
    for _ in range(substeps):
        k1 = f(xk, u)
        k2 = f(xk + h / 2 * k1, u)
        k3 = f(xk + h / 2 * k2, u)
        k4 = f(xk + h * k3, u)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [x, u], [xk], ["x", "u"], ["x_next"])


@dataclass(frozen=True)
class SystemModel:
    """Dynamics, costs and constraints of one control problem.

    Stage parameters ``p_k`` (dimension ``np_stage``) carry everything time-varying the
    MPC sees at prediction step ``k`` (reference, goal, projected obstacles).

    Attributes:
        name: system key (``cart_pendulum`` / ``collision_avoidance``).
        f: continuous dynamics ``xdot = f(x, u)``.
        dt: control interval (s).
        x_lb, x_ub: state bounds (hard for prediction steps k >= 1; the plant terminates outside).
        u_lb, u_ub: input bounds.
        np_stage: dimension of the stage parameter.
        stage_cost: ``l(x, u, p)``.
        hard: ``h(x, p) >= 0`` for k >= 1 (may have zero rows).
        soft: ``s(x, p) + slack >= 0``, slack >= 0, cost ``slack_weight * slack`` (may be empty).
        slack_weight: weight of the soft-constraint slack.
        z: value-function input ``z(x, p)`` (dimension ``nz``).
        state_names, input_names: one short name per state / input component (records,
            recordings and plots label the components with them); empty: ``x0, x1, ...`` / ``u0, ...``.
        initial_guesses: the system's own initial guesses for the multi-start MPC (SolverConfig
            ``starts``): ``initial_guesses(x0, P_stage, N) -> [(name, X (N+1, nx), U (N, nu)), ...]``
            from the measured state and the stage parameters of the solve; ``None``: none (the
            controller then tries only the warm and the cold start).
        stall_inputs: the input components whose being ~0 in the first input means "no progress"
            (the stall test of ``starts_mode: stall``, :func:`ahmpc.mpc.multistart.stalled`); empty: all.
            The unicycle's is its speed: standing still while turning in place is a stall.
        vf_anchor: indices of ``z`` whose linear coefficient the value-function fit fixes at 0
            (:func:`ahmpc.value_function.fit_quadratic`, ``anchor``), so that ``V`` is smallest
            where those features are 0; empty: an unconstrained fit.
    """

    name: str
    f: ca.Function
    dt: float
    x_lb: np.ndarray
    x_ub: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    np_stage: int
    stage_cost: ca.Function
    hard: ca.Function
    soft: ca.Function
    slack_weight: float
    z: ca.Function
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    initial_guesses: Callable[[np.ndarray, np.ndarray, int], list[tuple[str, np.ndarray, np.ndarray]]] | None = None
    stall_inputs: tuple[int, ...] = ()
    vf_anchor: tuple[int, ...] = ()
    # dimensions, read off the functions: state, input, value-function input, hard and soft rows
    nx: int = field(init=False)
    nu: int = field(init=False)
    nz: int = field(init=False)
    n_hard: int = field(init=False)
    n_soft: int = field(init=False)

    def __post_init__(self) -> None:
        sizes = {"nx": self.f.size1_in(0), "nu": self.f.size1_in(1), "nz": self.z.size1_out(0),
                 "n_hard": self.hard.size1_out(0), "n_soft": self.soft.size1_out(0)}
        for name, size in sizes.items():
            object.__setattr__(self, name, size)
        for kind, attr, prefix, n in (("state", "state_names", "x", self.nx), ("input", "input_names", "u", self.nu)):
            names = tuple(getattr(self, attr)) or tuple(f"{prefix}{i}" for i in range(n))  # unnamed: x0, x1, ...
            if len(names) != n:
                raise ValueError(f"{self.name}: {len(names)} {kind} names {names} for {n} components")
            object.__setattr__(self, attr, names)

    def discrete(self, substeps: int = 1) -> ca.Function:
        """RK4 discretisation with ``substeps`` steps per ``dt`` (MPC: 1; plant: more)."""
        return rk4(self.f, self.dt, substeps, f"F_{self.name}_{substeps}")
