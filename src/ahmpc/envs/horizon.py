"""The horizon-choosing environment (paper 3.1, docs/design.md §4): plant + MPC, action = horizon.

This closed loop is the one mechanism every result goes through: fixed-horizon data
collection, SAC training and test-set evaluation all step a :class:`HorizonEnv`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from ahmpc.config import Config, HorizonCostConfig, LearnerConfig, load_config
from ahmpc.envs import make_plant
from ahmpc.envs.plant import PlantEnv
from ahmpc.mpc import MPC, SolveRecord, WarmStart, make_mpc
from ahmpc.systems.numeric import NumericFunction
from ahmpc.tally import TALLY
from ahmpc.value_function import QuadraticValueFunction, ValueFunctionLearner


def action_to_horizon(a: float | np.ndarray, horizon_max: int) -> int:
    """Paper eq. (9): scale ``a in [-1, 1]`` linearly to ``[1, N_max]`` and round half up.

    Out-of-range actions are clipped first.
    """
    a = float(np.clip(np.asarray(a, dtype=float).ravel()[0], -1.0, 1.0))
    return int(np.floor(1.0 + (a + 1.0) / 2.0 * (horizon_max - 1) + 0.5))


def residual_horizon(a: float | np.ndarray, N_star: int, delta: float, horizon_max: int) -> int:
    """The residual action around ``N*``: ``clip(N* + round(delta a), 1, N_max)``, ``a`` clipped to
    ``[-1, 1]`` first and rounded half up (as :func:`action_to_horizon`); ``a = 0`` gives ``N*``."""
    a = float(np.clip(np.asarray(a, dtype=float).ravel()[0], -1.0, 1.0))
    return int(np.clip(N_star + np.floor(delta * a + 0.5), 1, horizon_max))


def signed_log(v: float) -> float:
    """``sign(v) log(1 + |v|)``: costs and values of any size on one scale; 0 for a non-finite ``v``."""
    return float(np.sign(v) * np.log1p(abs(v))) if np.isfinite(v) else 0.0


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


def decrease_margin(mpc: MPC, record: SolveRecord, P_stage: np.ndarray, theta: np.ndarray, alpha: float,
                    terminal_feedback: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                    extra_steps: int = 1) -> float:
    """Smallest ``V(z_k) - gamma V(z_{k+1}) - alpha l(x_k, u_k, p_k)`` over the checked steps.

    The test passes when the margin is ``>= 0``. Without ``terminal_feedback`` the checked
    step is the solution's last one; with it, ``extra_steps`` steps of
    ``u = clip(kappa(x, p_N))`` from ``x_N`` (Krener's test). See :mod:`ahmpc.agents.baselines`.
    """
    model, gamma = mpc.model, mpc.gamma
    V = _value_function(np.asarray(theta, dtype=np.float64).tobytes(), model.nz)
    z, stage_cost = _numeric(model.z), _numeric(model.stage_cost)
    N = record.N

    def value(x: np.ndarray, p: np.ndarray) -> float:
        return V(z(x, p)[0])

    def stage(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> float:
        return float(stage_cost(x, u, p)[0][0])

    if terminal_feedback is None:
        x, u, x_next = record.x_pred[N - 1], record.u_pred[N - 1], record.x_pred[N]
        p, p_next = P_stage[N - 1], P_stage[N]
        return value(x, p) - gamma * value(x_next, p_next) - alpha * stage(x, u, p)
    F = model.discrete(1)
    p = P_stage[N]
    x = np.asarray(record.x_pred[N], dtype=float)
    margins = []
    for _ in range(extra_steps):
        u = np.clip(np.asarray(terminal_feedback(x, p), dtype=float).reshape(model.nu), model.u_lb, model.u_ub)
        x_next = np.asarray(F(x, u)).ravel()
        margins.append(value(x, p) - gamma * value(x_next, p) - alpha * stage(x, u, p))
        x = x_next
    return float(min(margins))


@functools.lru_cache(maxsize=8)
def _numeric(function: Any) -> NumericFunction:
    """``function`` evaluated on numbers (bit for bit the ``DM`` call, :mod:`ahmpc.systems.numeric`),
    built once per function: :func:`decrease_margin` runs on every step of iterative deepening."""
    return NumericFunction(function)


@functools.lru_cache(maxsize=8)
def _value_function(theta: bytes, nz: int) -> QuadraticValueFunction:
    """The value function of the weights ``theta`` (as bytes), built and checked once per weights."""
    return QuadraticValueFunction.from_theta(np.frombuffer(theta, dtype=np.float64), nz)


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

        learner: how a learned policy acts and observes (:class:`~ahmpc.config.LearnerConfig`);
            ``None`` (fixed horizons, baselines): the paper's action and observation.
        N_star: the best fixed horizon, the centre of ``learner.action: residual``.
        grid: the horizons of ``learner.action: grid`` (``collect.horizons``).

    ## Action Space
    ``Box(-1, 1, (1,))``, mapped to the horizon ``N in [1, N_max]`` by :func:`action_to_horizon`
    (paper eq. 9), or with ``learner.action: residual`` to ``N*`` plus a bounded change
    (:func:`residual_horizon`); with ``learner.action: grid`` it is ``Discrete(len(grid))``, the
    index of a horizon of ``grid``; :meth:`step_horizon` takes ``N`` directly. With
    ``learner.hold = k > 1`` one :meth:`step` applies its horizon for ``k`` closed-loop steps
    (fewer at the episode's end) and returns their reward discounted by ``sac.gamma`` per step
    (SAC then discounts one decision by ``gamma ** k``: :func:`ahmpc.agents.sac.make_sac`); a policy acting through
    :meth:`step_horizon` keeps ``N`` between decisions itself (:meth:`decides_now`).

    ## Observation Space
    The plant's observation followed by the last applied input ``u_{t-1}``, scaled by
    ``1 / max(|u_max|, 1)`` per component (zero after a reset), then the learner's extras
    (:meth:`extras`, in this order): ``N_{t-1} / N_max`` (``previous_N``), ``t / t_max``, the
    last solve's predicted cost, its terminal value ``V(z(x_N))`` and decrease margin (all three
    as :func:`signed_log`, 0 before the episode's first solve or after a failed one), and the
    obstacles as projected at the longest horizon, relative to the vehicle (collision avoidance,
    scaled as the plant's own obstacle observation).

    ## Rewards
    ``-reward_scale * R`` with ``R = R_P(s') + lambda_C (t_max - t) R_C(s') + lambda_N N``
    (:func:`horizon_cost`): the plant's stage cost after the step, the violation penalty
    and the computation cost of the horizon; with ``learner.change_penalty`` the reward (never
    the recorded cost) also pays that much per unit of ``|N_t - N_{t-1}|``.

    ## Episode End
    As the plant: violations and the goal terminate, the time limit truncates.

    ``info`` has the same keys and shapes for every ``N`` (so the env can be vectorised);
    what depends on ``N`` is kept on the env: ``last_record`` (the MPC's solve record with its
    prediction) and ``P_stage`` (the stage parameters the MPC saw, ``(N+1, np)``).
    """

    metadata = {"render_modes": PlantEnv.metadata["render_modes"], "render_fps": PlantEnv.metadata["render_fps"]}

    def __init__(self, plant: PlantEnv, mpc: MPC, cost: HorizonCostConfig, terminal_cost: TerminalCost = None,
                 learner: LearnerConfig | None = None, N_star: int | None = None, gamma: float = 1.0,
                 grid: tuple[int, ...] | None = None):
        self.plant = plant
        self.gamma = gamma  # the learner's discount per closed-loop step (inside a held horizon)
        self.mpc = mpc
        self.cost = cost
        self.terminal_cost = terminal_cost
        self.horizon_max = mpc.horizon_max
        if learner is not None and learner.action == "residual" and not (N_star and 1 <= N_star <= mpc.horizon_max):
            raise ValueError(f"learner.action residual needs N* in [1, {mpc.horizon_max}], got {N_star!r}")
        if learner is not None and learner.action == "grid" and not (
                grid and all(1 <= n <= mpc.horizon_max for n in grid)):
            raise ValueError(f"learner.action grid needs horizons in [1, {mpc.horizon_max}], got {grid!r}")
        self.options, self.N_star, self.grid = learner, N_star, tuple(grid) if grid else None
        self.N_prev: int | None = None  # the horizon of the last step (None after a reset)
        self._solve: tuple | None = None  # (record, P_stage, theta) of the episode's last solve
        nu = plant.model.nu
        n_extra = extras_size(learner, plant)
        low = np.concatenate([plant.observation_space.low, np.full(nu + n_extra, -np.inf)]).astype(np.float32)
        high = np.concatenate([plant.observation_space.high, np.full(nu + n_extra, np.inf)]).astype(np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = (gym.spaces.Discrete(len(self.grid)) if learner is not None and learner.action == "grid"
                             else gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32))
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
        parts = [plant_obs, self.u_prev * u_scale]
        if self.options is not None:
            parts.append(self.extras())
        return np.concatenate(parts).astype(np.float32)

    def extras(self) -> np.ndarray:
        """The learner's observation extras (see the class docstring), empty without options."""
        o, plant = self.options, self.plant
        if o is None:
            return np.zeros(0)
        out: list[float] = []
        if o.previous_N:
            out.append(0.0 if self.N_prev is None else self.N_prev / self.horizon_max)
        if "time" in o.observations:
            out.append(plant.t / plant.max_steps)
        record, P_stage, theta = self._solve if self._solve is not None else (None, None, None)
        ok = record is not None and record.success and np.all(np.isfinite(record.x_pred))
        if "predicted_cost" in o.observations:
            out.append(signed_log(record.cost) if ok else 0.0)
        if "terminal_value" in o.observations:
            value = 0.0
            if ok and theta is not None:
                V = QuadraticValueFunction.from_theta(theta, plant.model.nz)
                value = signed_log(V(np.asarray(plant.model.z(record.x_pred[-1], P_stage[-1])).ravel()))
            out.append(value)
        if "decrease_margin" in o.observations:
            margin = 0.0
            if ok and theta is not None and record.N >= 1:
                margin = signed_log(decrease_margin(self.mpc, record, P_stage, theta, o.margin_alpha))
            out.append(margin)
        if "obstacles" in o.observations and hasattr(plant, "projected_obstacles"):
            from ahmpc.envs.collision_avoidance import OBS_SCALE

            far = plant.projected_obstacles(self.horizon_max + 1)[-1]
            out.extend(np.concatenate([(far[:, :2] - plant.x[:2]) * OBS_SCALE, far[:, 2:3]], axis=1).ravel())
        return np.asarray(out, dtype=float)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.plant.reset(seed=seed, options=options)
        self.u_prev = np.zeros(self.plant.model.nu)
        self.warm = None
        self.N_prev, self._solve = None, None
        return self._obs(obs), info

    def action_horizon(self, action) -> int:
        """The horizon of an agent's action: paper eq. (9), the residual around ``N*``, or the grid's horizon at that index."""
        o = self.options
        if o is not None and o.action == "residual":
            return residual_horizon(action, self.N_star, o.delta, self.horizon_max)
        if o is not None and o.action == "grid":
            return self.grid[int(np.asarray(action).reshape(-1)[0])]
        return action_to_horizon(action, self.horizon_max)

    @property
    def hold(self) -> int:
        return 1 if self.options is None else self.options.hold

    def decides_now(self) -> bool:
        """Whether the next step takes a new decision: every ``hold`` steps of the episode
        (``t = 0, hold, 2 hold, ...``); otherwise the horizon of the last step is kept."""
        return self.N_prev is None or self.plant.t % self.hold == 0

    def step(self, action):
        N = self.action_horizon(action)
        version = self.vf_version
        obs, reward, terminated, truncated, info = self.step_horizon(N)
        discount = 1.0
        while not (terminated or truncated or self.decides_now()):  # the rest of the hold
            obs, r, terminated, truncated, info = self.step_horizon(N)
            discount *= self.gamma
            reward += discount * r  # the return of the hold, discounted as one step at a time
        if self.options is not None:
            info["vf_version"] = version  # the oldest value function this step's solves used
        return obs, reward, terminated, truncated, info

    @property
    def vf_version(self) -> int:
        """How many refits the terminal cost has had (0 for a fixed one): the value function's version."""
        return 0 if self.learner is None else self.learner.n_fits

    def step_horizon(self, N: int, solved: tuple[SolveRecord, WarmStart] | None = None):
        """One closed-loop step with horizon ``N`` (what every horizon policy calls).

        ``solved``: this step's solve at ``N`` (record and warm start), made already by a policy
        that solves the MPC itself (iterative deepening) from this state, warm start, stage
        parameters and value function; it is taken instead of solving the same problem again.
        An out-of-range ``N`` raises ``ValueError`` from :meth:`MPC.ocp`.
        """
        plant = self.plant
        self.mpc.ocp(N)  # validates N before any parameter is computed
        if solved is not None and solved[0].N != N:
            raise ValueError(f"step_horizon({N}) was handed a solve of horizon {solved[0].N}")
        P_stage = self.P_stage = plant.mpc_parameters(N)
        if solved is None:
            record, self.warm = self.mpc.solve(N, plant.x, self.u_prev, P_stage, self.theta, self.warm)
        else:
            record, self.warm = solved
        TALLY.step(plant.model.name, N)
        self.last_record = record
        self._solve = (record, P_stage, self.theta)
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
        penalty = 0.0
        if self.options is not None and self.N_prev is not None:
            penalty = self.options.change_penalty * abs(N - self.N_prev)
        self.N_prev = N
        reward = -self.cost.reward_scale * (parts["cost_total"] + penalty)
        return self._obs(obs), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        return self.plant.render()


def extras_size(learner: LearnerConfig | None, plant: PlantEnv) -> int:
    """The number of observation extras of :meth:`HorizonEnv.extras` for ``learner`` on ``plant``."""
    if learner is None:
        return 0
    scalars = ("time", "predicted_cost", "terminal_value", "decrease_margin")
    n = int(learner.previous_N) + sum(name in learner.observations for name in scalars)
    if "obstacles" in learner.observations and hasattr(plant, "projected_obstacles"):
        n += 3 * plant.cfg.n_obstacles
    return n


def make_horizon_env(cfg: Config | None, system: str, mpc: MPC | None = None, terminal_cost: TerminalCost = None,
                     render_mode: str | None = None, learner: LearnerConfig | None = None,
                     N_star: int | None = None) -> HorizonEnv:
    """Horizon env of ``system``; ``mpc`` may be shared between envs (it is stateless).

    ``terminal_cost`` (``None``, a value function or a learner), ``learner`` and ``N_star``
    (a learned policy's action and observation): see :class:`HorizonEnv`.
    """
    cfg = cfg or load_config()
    plant = make_plant(cfg, system, render_mode)
    return HorizonEnv(plant, mpc or make_mpc(cfg, system), getattr(cfg.horizon_policy, system), terminal_cost,
                      learner, N_star, cfg.sac.gamma, cfg.collect.horizons)


# entry points of the registered horizon-env ids (ahmpc.registration)
def make_cart_pendulum_horizon(cfg: Config | None = None, **kwargs) -> HorizonEnv:
    return make_horizon_env(cfg, "cart_pendulum", **kwargs)


def make_collision_avoidance_horizon(cfg: Config | None = None, **kwargs) -> HorizonEnv:
    return make_horizon_env(cfg, "collision_avoidance", **kwargs)
