"""Rollout policy improvement over a fixed horizon: a privileged estimate of per-step headroom.

:class:`RolloutImprovement` (Bertsekas' rollout with a fixed-horizon base policy) is bound to
its :class:`~ahmpc.envs.horizon.HorizonEnv`, like iterative deepening. At a decision step it
copies the closed loop's state (:func:`snapshot`: plant state and time, last input, warm
start), and for every horizon ``N`` of its grid it simulates, on that copy, ``N`` for
``hold`` steps and then the base horizon ``N*`` until the episode ends. It applies the ``N``
whose simulated episode total from here is the cheapest (ties: ``N*``, then the shorter), and
restores the state before the env takes the step. The plant, the MPC and every stored episode
are deterministic, so a simulation repeats the closed loop exactly.

**It is privileged**: it simulates the true plant, including the obstacles the MPC only sees
through its biased sensor. Its gain over ``N*`` estimates how much a horizon policy could
gain per step starting from ``N*``; it is a bound to compare learners against, not a
competitor. Its simulations are not charged to the episode (the episode's computation cost is
``lambda_N`` times the applied horizon, as for any policy); how many steps they took is kept
in :attr:`RolloutImprovement.simulated_steps` (per episode: ``episode_simulated_steps``, the
``simulated_steps`` column of the stage's episode rows).

**It never loses to its base**, on every episode: the candidate ``N*`` held and then
continued with ``N*`` is the base policy's own continuation, so the chosen total is at most
the base's from the current state, and the next decision's ``N*`` candidate is exactly the
tail of the plan chosen now (kept, not simulated again). By induction the realised total is
at most the base's (``tests/test_headroom.py`` checks this on both systems).

Cost: about ``(len(horizons) - 1) * T**2 / (2 * hold)`` simulated steps for an episode of ``T``
steps; ``hold = 1`` is the per-step rollout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ahmpc.envs.horizon import HorizonEnv


@dataclass(frozen=True)
class LoopState:
    """What a closed-loop step changes: enough to repeat the loop from here exactly."""

    x: np.ndarray
    t: int
    trajectory_length: int
    u_prev: np.ndarray
    warm: Any
    last_record: Any
    P_stage: Any


def snapshot(env: HorizonEnv) -> LoopState:
    """The closed loop's state now (a fixed terminal cost only: a learner would learn from the copy)."""
    if env.learner is not None:
        raise ValueError("rollout needs a fixed terminal cost: the env's is a ValueFunctionLearner, "
                         "which would learn from the simulated steps")
    plant = env.plant
    return LoopState(plant.x.copy(), plant.t, len(plant.trajectory), env.u_prev.copy(), env.warm, env.last_record,
                     env.P_stage)


def restore(env: HorizonEnv, state: LoopState) -> None:
    """Put the closed loop back to ``state`` (the episode spec itself is never changed by a step)."""
    plant = env.plant
    plant.x, plant.t = state.x.copy(), state.t
    del plant.trajectory[state.trajectory_length:]
    env.u_prev, env.warm, env.last_record, env.P_stage = state.u_prev.copy(), state.warm, state.last_record, state.P_stage


@dataclass
class RolloutImprovement:
    """One-step lookahead over the base horizon ``base_N`` (module docstring).

    Attributes:
        env: the env it is bound to (it reads and restores its state).
        base_N: the base policy's horizon ``N*``.
        horizons: the candidate horizons (``base_N`` among them or not: it is always tried).
        hold: steps a chosen horizon is kept before the next decision (``1``: every step).
        simulated_steps: closed-loop steps simulated so far.
        episode_simulated_steps: the same per episode, in the order they were run.
    """

    env: HorizonEnv
    base_N: int
    horizons: Sequence[int]
    hold: int = 1
    name: str = "rollout"
    simulated_steps: int = 0
    episode_simulated_steps: list[int] = field(default_factory=list)
    _N: int = field(default=0, init=False, repr=False)
    _left: int = field(default=0, init=False, repr=False)
    _tail: list[float] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.hold < 1:
            raise ValueError(f"hold must be >= 1, got {self.hold}")
        self.candidates = tuple(sorted({int(n) for n in self.horizons} | {int(self.base_N)}))

    def _simulate(self, N: int) -> list[float]:
        """Per-step totals of ``N`` for ``hold`` steps, then ``base_N`` to the episode's end, from now."""
        env, costs = self.env, []
        while True:
            n = N if len(costs) < self.hold else self.base_N
            _, _, terminated, truncated, info = env.step_horizon(n)
            costs.append(float(info["cost_total"]))
            if terminated or truncated:
                break
        self.simulated_steps += len(costs)
        self.episode_simulated_steps[-1] += len(costs)
        return costs

    def horizon(self, obs: np.ndarray) -> int:
        env = self.env
        if env.plant.t == 0:  # a new episode: no plan yet
            self._left, self._tail = 0, None
            self.episode_simulated_steps.append(0)
        if self._left > 0:
            self._left -= 1
            return self._N
        start = snapshot(env)
        plans = {}
        for N in self.candidates:
            if N == self.base_N and self._tail is not None:
                plans[N] = self._tail  # the base continuation of the plan chosen at the last decision
                continue
            plans[N] = self._simulate(N)
            restore(env, start)
        totals = {N: float(np.sum(c)) for N, c in plans.items()}
        best = min(self.candidates, key=lambda N: (totals[N], N != self.base_N, N))
        self._N, self._left, self._tail = best, self.hold - 1, plans[best][self.hold:] or None
        return best
