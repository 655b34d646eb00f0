"""The one closed loop of the study: a horizon policy drives a :class:`HorizonEnv`.

:func:`closed_loop` is used by fixed-horizon data collection (:mod:`ahmpc.collect`, a step
budget from seeded resets, a value-function learner as terminal cost), test-set evaluation
and the SAC training curve (:mod:`ahmpc.rollout.evaluate`, stored episodes, optional
recording frames; a policy that solves several horizons per step, such as iterative
deepening, is charged for all of them: :func:`charge_every_solve`) and the MPC benchmark (:mod:`ahmpc.tools.bench`, seeded episodes). SB3's
``learn()`` steps the same env through ``env.step``.

It yields one :class:`Step` per closed-loop step; the caller reads what it needs (the env's
``last_record`` and ``P_stage`` belong to the step just yielded) before asking for the next.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ahmpc.agents import HorizonPolicy
from ahmpc.envs.horizon import HorizonEnv, TerminalCost
from ahmpc.mpc import SolveRecord

KEEP = object()  # terminal_cost default: leave the env's as it is

# step quantities a recording frame takes from ``info`` (the rest comes from the plant)
FRAME_KEYS = ("t", "x", "u", "N", "stage_cost", "cost_performance", "cost_computation", "cost_constraint", "success")


@dataclass(frozen=True)
class Step:
    """One closed-loop step.

    Attributes:
        episode: index of the episode within this run (0, 1, ...).
        k: index of the step within its episode (0: the episode's first, cold-started solve).
        N: horizon the policy chose.
        info: the env's step info (:meth:`HorizonEnv.step_horizon`).
        record: the MPC's solve record (prediction, wall time, status).
        terminated, truncated: the env's episode end flags.
        frame: what a recording of this step needs (``frames=True`` only), else ``None``.
    """

    episode: int
    k: int
    N: int
    info: dict[str, Any]
    record: SolveRecord
    terminated: bool
    truncated: bool
    frame: dict[str, Any] | None = None

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def recording_frame(env: HorizonEnv, info: dict[str, Any]) -> dict[str, Any]:
    """The step just taken as :func:`ahmpc.logging.rerun.record_episode` reads it."""
    rec = env.last_record
    return {**{k: info[k] for k in FRAME_KEYS}, "solve_time_s": rec.solve_time_s,
            "drawing": env.plant.recording_frame(info["x"], rec.x_pred, env.P_stage)}


def charge_every_solve(env: HorizonEnv, info: dict[str, Any], choice: Any) -> dict[str, Any]:
    """The step ``info`` of a policy that solved several horizons itself before choosing
    (``policy.last_choice``, an :class:`ahmpc.agents.baselines.HorizonChoice`, e.g. iterative
    deepening): its computation cost is ``lambda_N`` times the sum of every horizon tried (the
    total changes by the difference), its solve time the summed time of those solves, and
    ``horizons_tried`` how many there were. The env takes the policy's solve of the chosen
    horizon (``policy.last_solve``) instead of solving it again."""
    computation = choice.computation_cost(env.cost.lambda_N)
    return {**info, "cost_computation": computation,
            "cost_total": info["cost_total"] - info["cost_computation"] + computation,
            "solve_time_s": choice.solve_time_s, "horizons_tried": len(choice.tried)}


def closed_loop(env: HorizonEnv, policy: HorizonPolicy, *, episodes: Sequence[dict] | None = None,
                seeds: Iterable[int] | None = None, steps: int | None = None,
                terminal_cost: TerminalCost | object = KEEP, frames: bool = False) -> Iterator[Step]:
    """Run ``policy`` on ``env`` and yield every step.

    Episodes start either from stored episode specs (``episodes``, each run to its end) or from
    reset seeds (``seeds``, one per episode, drawn by the caller from :mod:`ahmpc.seeding`).
    With ``steps`` the run stops after that many steps in total (an episode may be cut; a new
    episode is reset from the next seed when one ends). ``terminal_cost`` is set on the env
    first (see :class:`HorizonEnv`); ``frames`` adds the recording frame to every step.
    """
    if (episodes is None) == (seeds is None):
        raise ValueError("closed_loop needs exactly one of episodes= (stored specs) or seeds= (reset seeds)")
    if steps is not None and steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if terminal_cost is not KEEP:
        env.terminal_cost = terminal_cost
    resets = ({"options": {"episode": e}} for e in episodes) if episodes is not None else ({"seed": s} for s in seeds)
    taken = 0
    for i, reset in enumerate(resets):
        if steps is not None and taken >= steps:
            return
        obs, _ = env.reset(**reset)
        for k in range(env.plant.max_steps):
            N = int(policy.horizon(obs))
            # a policy that solved this step's MPC itself hands its solve of N over (not solved twice)
            obs, _, terminated, truncated, info = env.step_horizon(N, getattr(policy, "last_solve", None))
            if (choice := getattr(policy, "last_choice", None)) is not None:
                info = charge_every_solve(env, info, choice)
            taken += 1
            frame = recording_frame(env, info) if frames else None
            yield Step(i, k, N, info, env.last_record, terminated, truncated, frame)
            if terminated or truncated or (steps is not None and taken >= steps):
                break


@dataclass
class RandomHorizon:
    """``N ~ U{1..horizon_max}`` every step, from ``rng`` (the benchmark's switching run)."""

    rng: np.random.Generator
    horizon_max: int
    name: str = "switching"

    def horizon(self, obs: np.ndarray) -> int:
        return int(self.rng.integers(1, self.horizon_max + 1))
