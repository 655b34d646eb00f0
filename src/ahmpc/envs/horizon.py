"""The horizon-choosing environment (paper 3.1, docs/design.md §4): plant + MPC, action = horizon.

This closed loop is the one mechanism every result goes through: fixed-horizon data
collection, SAC training and test-set evaluation all step a :class:`HorizonEnv`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ahmpc.config import Config, HorizonCostConfig, load_config
from ahmpc.envs import make_plant
from ahmpc.envs.plant import PlantEnv
from ahmpc.mpc import MPC, WarmStart, make_mpc
from ahmpc.value_function import QuadraticValueFunction, ValueFunctionLearner


def action_to_horizon(a: float | np.ndarray, horizon_max: int) -> int:
    """Paper eq. (9): scale ``a in [-1, 1]`` linearly to ``[1, N_max]`` and round half up.

    Out-of-range actions are clipped first.
    """
    a = float(np.clip(np.asarray(a, dtype=float).ravel()[0], -1.0, 1.0))
    return int(np.floor(1.0 + (a + 1.0) / 2.0 * (horizon_max - 1) + 0.5))


def horizon_to_action(N: int, horizon_max: int) -> float:
    """Inverse of :func:`action_to_horizon` (the centre of ``N``'s rounding interval)."""
    if horizon_max == 1:
        return 0.0
    return 2.0 * (N - 1) / (horizon_max - 1) - 1.0


def horizon_cost(R_P: float, violation: bool, t_after: int, t_max: int, N: int, cost: HorizonCostConfig) -> dict[str, float]:
    """``R = R_P(s') + lambda_C (t_max - t) R_C(s') + lambda_N N`` with its parts.

    ``t_after`` is the number of steps taken including this one, so a violation on the
    last admissible step costs nothing extra and one at the first costs ``t_max - 1``.
    """
    performance = float(R_P)
    constraint = cost.lambda_C * (t_max - t_after) * float(violation)
    computation = cost.lambda_N * N
    return {"cost_performance": performance, "cost_constraint": constraint, "cost_computation": computation,
            "cost_total": performance + constraint + computation}


TerminalCost = QuadraticValueFunction | ValueFunctionLearner | None


class HorizonEnv(gym.Env):
    """Plant and MPC in closed loop; the agent picks the horizon ``N`` every step.

    Args:
        plant: a plant env (cart-pendulum or collision avoidance).
        mpc: the variable-horizon MPC of the same system.
        cost: weights ``lambda_N``, ``lambda_C`` and the reward scale.
        terminal_cost: the MPC's terminal cost, the one way to set it (also later, by
            assigning ``env.terminal_cost``): ``None`` (no value function), a fixed
            :class:`QuadraticValueFunction`, or a :class:`ValueFunctionLearner` to which every
            transition is added and whose current fit is the terminal cost (joint learning;
            the solver is never rebuilt, the weights are NLP parameters).

    ## Action Space
    ``Box(-1, 1, (1,))``, mapped to the horizon ``N in [1, N_max]`` by :func:`action_to_horizon`
    (paper eq. 9); :meth:`step_horizon` takes ``N`` directly.

    ## Observation Space
    The plant's observation followed by the last applied input ``u_{t-1}``, scaled by
    ``1 / max(|u_max|, 1)`` per component (zero after a reset).

    ## Rewards
    ``-reward_scale * R`` with ``R = R_P(s') + lambda_C (t_max - t) R_C(s') + lambda_N N``
    (:func:`horizon_cost`): the plant's stage cost after the step, the violation penalty
    and the computation cost of the horizon.

    ## Episode End
    As the plant: violations and the goal terminate, the time limit truncates.

    ``info`` has the same keys and shapes for every ``N`` (so the env can be vectorised);
    what depends on ``N`` is kept on the env: ``last_record`` (the MPC's solve record with its
    prediction) and ``P_stage`` (the stage parameters the MPC saw, ``(N+1, np)``).
    """

    metadata = {"render_modes": PlantEnv.metadata["render_modes"], "render_fps": PlantEnv.metadata["render_fps"]}

    def __init__(self, plant: PlantEnv, mpc: MPC, cost: HorizonCostConfig, terminal_cost: TerminalCost = None):
        self.plant = plant
        self.mpc = mpc
        self.cost = cost
        self.terminal_cost = terminal_cost
        self.horizon_max = mpc.horizon_max
        nu = plant.model.nu
        low = np.concatenate([plant.observation_space.low, np.full(nu, -np.inf)]).astype(np.float32)
        high = np.concatenate([plant.observation_space.high, np.full(nu, np.inf)]).astype(np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.render_mode = plant.render_mode
        self.u_prev = np.zeros(nu)
        self.warm: WarmStart | None = None
        self.last_record = None
        self.P_stage: np.ndarray | None = None

    @property
    def terminal_cost(self) -> TerminalCost:
        return self._terminal_cost

    @terminal_cost.setter
    def terminal_cost(self, value: TerminalCost) -> None:
        if value is not None and not isinstance(value, (QuadraticValueFunction, ValueFunctionLearner)):
            raise TypeError(f"terminal_cost must be None, a QuadraticValueFunction or a ValueFunctionLearner, "
                            f"got {type(value).__name__}")
        self._terminal_cost = value

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("value_function", "learner"):  # the two former spellings: fail loudly, never silently
            raise AttributeError(f"HorizonEnv.{name} is gone: set env.terminal_cost (None, a value function or a "
                                 f"learner) instead")
        super().__setattr__(name, value)

    @property
    def learner(self) -> ValueFunctionLearner | None:
        """The terminal cost if it is being learned, else ``None`` (read-only view)."""
        return self._terminal_cost if isinstance(self._terminal_cost, ValueFunctionLearner) else None

    @property
    def theta(self) -> np.ndarray | None:
        """Terminal-cost weights the MPC uses now."""
        tc = self._terminal_cost
        vf = tc.vf if isinstance(tc, ValueFunctionLearner) else tc
        return None if vf is None else vf.theta

    def _obs(self, plant_obs: np.ndarray) -> np.ndarray:
        u_scale = 1.0 / np.maximum(np.abs(self.plant.model.u_ub), 1.0)
        return np.concatenate([plant_obs, self.u_prev * u_scale]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.plant.reset(seed=seed, options=options)
        self.u_prev = np.zeros(self.plant.model.nu)
        self.warm = None
        return self._obs(obs), info

    def step(self, action):
        return self.step_horizon(action_to_horizon(action, self.horizon_max))

    def step_horizon(self, N: int):
        """One closed-loop step with horizon ``N`` (what every horizon policy calls).

        An out-of-range ``N`` raises ``ValueError`` from :meth:`MPC.ocp`.
        """
        plant = self.plant
        self.mpc.ocp(N)  # validates N before any parameter is computed
        P_stage = self.P_stage = plant.mpc_parameters(N)
        record, self.warm = self.mpc.solve(N, plant.x, self.u_prev, P_stage, self.theta, self.warm)
        self.last_record = record
        obs, _, terminated, truncated, pinfo = plant.step(record.u0)
        self.u_prev = pinfo["u"]
        parts = horizon_cost(pinfo["stage_cost_next"], pinfo["violation"], plant.t, plant.max_steps, N, self.cost)
        refit = False
        if self.learner is not None:
            refit = self.learner.add(pinfo["z"], pinfo["stage_cost"], pinfo["z_next"], terminated,
                                     terminated or truncated, terminal_value=parts["cost_constraint"])
        # The full solve record (predictions, measured wall time) is ``self.last_record``;
        # info keeps only what is deterministic (same seed, same info) and of fixed shape.
        info: dict[str, Any] = {
            **pinfo, **parts, "N": N, "vf_refit": refit,
            "success": record.success, "iterations": record.iterations,
            "fallback_used": record.fallback_used, "plan_reused": record.plan_reused,
        }
        reward = -self.cost.reward_scale * parts["cost_total"]
        return self._obs(obs), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        return self.plant.render()


def make_horizon_env(cfg: Config | None, system: str, mpc: MPC | None = None, terminal_cost: TerminalCost = None,
                     render_mode: str | None = None) -> HorizonEnv:
    """Horizon env of ``system``; ``mpc`` may be shared between envs (it is stateless).

    ``terminal_cost`` (``None``, a value function or a learner): see :class:`HorizonEnv`.
    """
    cfg = cfg or load_config()
    plant = make_plant(cfg, system, render_mode)
    return HorizonEnv(plant, mpc or make_mpc(cfg, system), getattr(cfg.horizon_policy, system), terminal_cost)


# entry points of the registered horizon-env ids (ahmpc.registration)
def make_cart_pendulum_horizon(cfg: Config | None = None, **kwargs) -> HorizonEnv:
    return make_horizon_env(cfg, "cart_pendulum", **kwargs)


def make_collision_avoidance_horizon(cfg: Config | None = None, **kwargs) -> HorizonEnv:
    return make_horizon_env(cfg, "collision_avoidance", **kwargs)
