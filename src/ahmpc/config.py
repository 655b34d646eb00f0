"""Strict configuration: ``params.yaml`` mirrored as frozen, typed dataclasses.

Every number of the study lives in ``params.yaml``. :func:`load_config` builds a
:class:`Config` from it and fails at once, with one message naming the file and the key,
on an unknown, missing or duplicate key, a wrong type or an out-of-range value.

Without a path, :func:`load_config` reads ``params.yaml`` of the working directory (where
the pipeline runs) and otherwise the copy shipped inside the package
(``ahmpc/params.yaml``, kept equal to the project's file by ``tests/test_config.py``), so
``gym.make("ahmpc/CartPendulum-v0")`` works from any directory.

``python -m ahmpc.config --check [--params FILE]`` checks a params file (``make study``
runs it before ``dvc repro``, which deletes a stage's outputs before running it).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import typing
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Iterable
from typing import Any, Literal

import yaml

from ahmpc.errors import UserError

SYSTEMS = ("cart_pendulum", "collision_avoidance")
# the stored episode sets (params sections of the same names; docs/protocol.md says which set decides what)
EPISODE_SETS = ("validation", "test", "evaluation")


PARAMS_FILE = "params.yaml"  # the study's parameters, in the working directory
DEFAULT_PARAMS = Path(__file__).with_name("params.yaml")  # the copy shipped with the package


class ConfigError(UserError, ValueError):
    """A bad params file: the message names the file (once loaded from one) and the key."""


def _positive(v: float) -> bool:
    return v > 0


def _nonneg(v: float) -> bool:
    return v >= 0


def check(cond: bool, key: str, expected: str, value: Any) -> None:
    if not cond:
        raise ConfigError(f"'{key}' must be {expected}, got {value!r}")


# value-function inputs z of the unicycle (ahmpc.systems.collision_avoidance.features)
VFFeatures = Literal["goal", "reference", "reference_time", "heading"]


@dataclass(frozen=True)
class CartPendulumConfig:
    """Cart-pendulum of paper eq. (10) and its episode distribution (docs/design.md §1.1)."""

    m: float  # kg, pole mass
    M: float  # kg, total mass (cart + pole)
    l: float  # m, half length of the pole
    g: float  # m/s^2
    dt: float  # s
    max_steps: int
    plant_substeps: int
    u_max: float  # N
    eta_max: float  # m
    beta_max: float  # rad
    position_weight: float
    input_weight: float
    reference_low: float  # m
    reference_high: float  # m
    reference_period: int  # steps
    init_eta: float  # m, half-width
    init_v: float  # m/s
    init_beta: float  # rad
    init_omega: float  # rad/s

    def validate(self, key: str) -> None:
        for name in ("m", "M", "l", "g", "dt", "u_max", "eta_max", "beta_max"):
            check(_positive(getattr(self, name)), f"{key}.{name}", "> 0", getattr(self, name))
        check(self.M > self.m, f"{key}.M", "> m (total mass includes the pole)", self.M)
        for name in ("max_steps", "plant_substeps", "reference_period"):
            check(getattr(self, name) >= 1, f"{key}.{name}", ">= 1", getattr(self, name))
        for name in ("position_weight", "input_weight", "init_eta", "init_v", "init_beta", "init_omega"):
            check(_nonneg(getattr(self, name)), f"{key}.{name}", ">= 0", getattr(self, name))
        check(self.reference_low <= self.reference_high, f"{key}.reference_low", "<= reference_high", self.reference_low)
        check(-self.eta_max < self.reference_low, f"{key}.reference_low", f"> -eta_max = {-self.eta_max}", self.reference_low)
        check(self.reference_high < self.eta_max, f"{key}.reference_high", f"< eta_max = {self.eta_max}", self.reference_high)
        check(self.init_eta < self.eta_max, f"{key}.init_eta", "< eta_max", self.init_eta)
        check(self.init_beta < self.beta_max, f"{key}.init_beta", "< beta_max", self.init_beta)


@dataclass(frozen=True)
class CollisionAvoidanceConfig:
    """Unicycle among uncertain obstacles (docs/design.md §1.2)."""

    dt: float  # s
    max_steps: int
    plant_substeps: int
    us_max: float  # m/s
    uw_max: float  # rad/s
    ref_heading_max_deg: float  # deg
    ref_length_min: int  # steps
    ref_length_max: int  # steps
    ref_step: float  # m per step
    goal_tolerance: float  # m
    n_obstacles: int
    obstacle_radius_min: float  # m
    obstacle_radius_max: float  # m
    obstacle_clearance: float  # multiples of r
    bias_xy_min: float  # m
    bias_xy_max: float  # m
    bias_r_min: float  # m
    bias_r_max: float  # m
    bias_distance_scale: float  # m
    bias_mode: Literal["episode", "step"]
    vf_features: VFFeatures
    vf_anchor: Literal["none", "reference"]  # value-function fit: no linear term in the position relative to the reference
    soft_radius_factor: float
    slack_weight: float

    def validate(self, key: str) -> None:
        for name in ("dt", "us_max", "uw_max", "ref_step", "goal_tolerance", "obstacle_radius_min",
                     "bias_distance_scale", "soft_radius_factor"):
            check(_positive(getattr(self, name)), f"{key}.{name}", "> 0", getattr(self, name))
        for name in ("max_steps", "plant_substeps", "ref_length_min"):
            check(getattr(self, name) >= 1, f"{key}.{name}", ">= 1", getattr(self, name))
        check(self.n_obstacles >= 0, f"{key}.n_obstacles", ">= 0", self.n_obstacles)
        check(self.ref_length_max >= self.ref_length_min, f"{key}.ref_length_max", ">= ref_length_min", self.ref_length_max)
        check(self.obstacle_radius_max >= self.obstacle_radius_min, f"{key}.obstacle_radius_max", ">= obstacle_radius_min", self.obstacle_radius_max)
        check(self.bias_xy_max >= self.bias_xy_min >= 0, f"{key}.bias_xy_min", "in [0, bias_xy_max]", self.bias_xy_min)
        check(self.bias_r_max >= self.bias_r_min >= 0, f"{key}.bias_r_min", "in [0, bias_r_max]", self.bias_r_min)
        check(0 < self.ref_heading_max_deg < 90, f"{key}.ref_heading_max_deg", "in (0, 90)", self.ref_heading_max_deg)
        check(self.soft_radius_factor >= 1, f"{key}.soft_radius_factor", ">= 1", self.soft_radius_factor)
        check(_nonneg(self.slack_weight), f"{key}.slack_weight", ">= 0", self.slack_weight)
        check(self.obstacle_clearance >= 0, f"{key}.obstacle_clearance", ">= 0", self.obstacle_clearance)


@dataclass(frozen=True)
class SolverConfig:
    """NLP solver of one system's MPC."""

    solver: Literal["fatrop", "ipopt"]
    fallback: Literal["fatrop", "ipopt", "none"]
    input_change_weight: float  # [D], scalar times identity
    max_iter: int
    tol: float
    jit: bool  # compile the NLP functions to C (gcc, one library per system cached on disk: ahmpc.mpc.compiled)
    # multi-start (ahmpc.mpc.multistart, docs/design_choices.md): initial guesses tried per
    # solve, the shifted warm start first (1: warm start only), then the system's guesses, then a
    # cold start; at every step ("always") or only after a failed or stalled solve ("stall")
    starts: int = 1
    starts_mode: Literal["always", "stall"] = "stall"
    stall_tol: float = 1e-3  # "stall": u0 within stall_tol of 0 relative to its bounds (SystemModel.stall_inputs)
    # wall-time limit of one IPOPT solve (its option max_wall_time); a solve that reaches it is a
    # failed solve. fatrop has no such option: a solve still running at twice the limit ends its
    # process (ahmpc.mpc.buffered), and the MPC refuses non-finite inputs before solving
    max_wall_time_s: float = 60.0

    def validate(self, key: str) -> None:
        check(self.input_change_weight >= 0, f"{key}.input_change_weight", ">= 0", self.input_change_weight)
        check(self.max_iter >= 1, f"{key}.max_iter", ">= 1", self.max_iter)
        check(self.starts >= 1, f"{key}.starts", ">= 1", self.starts)
        check(self.stall_tol >= 0, f"{key}.stall_tol", ">= 0", self.stall_tol)
        for name in ("tol", "max_wall_time_s"):
            check(getattr(self, name) > 0, f"{key}.{name}", "> 0", getattr(self, name))


@dataclass(frozen=True)
class MPCConfig:
    gamma: float
    horizon_max: int
    cart_pendulum: SolverConfig
    collision_avoidance: SolverConfig

    def validate(self, key: str) -> None:
        check(0 < self.gamma <= 1, f"{key}.gamma", "in (0, 1]", self.gamma)
        check(self.horizon_max >= 1, f"{key}.horizon_max", ">= 1", self.horizon_max)


@dataclass(frozen=True)
class ValueFunctionConfig:
    """Learning the MPC's terminal cost (``ahmpc.value_function``, ``ahmpc.collect``)."""

    n_step: int  # Bellman bootstrap length [n]
    refit_every: int  # steps [K]
    iterations: int  # fitted value iteration sweeps per refit
    ridge: float
    min_samples: int
    solver: str
    structure: Literal["full", "diagonal"]  # P with every cross term, or diagonal (authors' variant)
    fit_mode: Literal["joint", "offline"]  # collection: refit in the loop, or no VF in the loop and one fit at the end
    polyak: float  # refit moves theta this fraction of the way to the new fit (1: replacement)
    violation: Literal["none", "penalty"]  # target after a violation: nothing, or the horizon env's constraint cost
    lower_bound: Literal["none", "zero"]  # fit unconstrained off the data, or V >= 0 for every z (a cost-to-go)

    def validate(self, key: str) -> None:
        for name in ("n_step", "refit_every", "iterations", "min_samples"):
            check(getattr(self, name) >= 1, f"{key}.{name}", ">= 1", getattr(self, name))
        check(self.ridge >= 0, f"{key}.ridge", ">= 0", self.ridge)
        check(0 < self.polyak <= 1, f"{key}.polyak", "in (0, 1]", self.polyak)
        import cvxpy  # the solvers this machine has; the fit needs one of them

        installed = cvxpy.installed_solvers()
        check(self.solver in installed, f"{key}.solver", f"a cvxpy solver installed here, one of {installed}", self.solver)


@dataclass(frozen=True)
class CollectConfig:
    horizons: tuple[int, ...]
    steps: int
    seed: int
    replicates: int  # independent collections per horizon (seeds: ahmpc.seeding.replicate_seed)
    workers: int

    def validate(self, key: str) -> None:
        check(self.replicates >= 1, f"{key}.replicates", ">= 1", self.replicates)
        check(len(self.horizons) > 0, f"{key}.horizons", "a non-empty list", list(self.horizons))
        check(self.steps >= 1, f"{key}.steps", ">= 1", self.steps)
        check(self.workers >= 1, f"{key}.workers", ">= 1", self.workers)
        check(self.seed >= 0, f"{key}.seed", ">= 0", self.seed)
        check(len(set(self.horizons)) == len(self.horizons), f"{key}.horizons", "without duplicates", list(self.horizons))


@dataclass(frozen=True)
class HorizonCostConfig:
    lambda_N: float  # computation weight
    lambda_C: float  # constraint weight
    reward_scale: float

    def validate(self, key: str) -> None:
        check(self.lambda_N >= 0, f"{key}.lambda_N", ">= 0", self.lambda_N)
        check(self.lambda_C >= 0, f"{key}.lambda_C", ">= 0", self.lambda_C)
        check(self.reward_scale > 0, f"{key}.reward_scale", "> 0", self.reward_scale)


@dataclass(frozen=True)
class HorizonPolicyConfig:
    cart_pendulum: HorizonCostConfig
    collision_avoidance: HorizonCostConfig


@dataclass(frozen=True)
class SACConfig:
    seeds: tuple[int, ...]
    total_steps: int
    eval_every: int
    learning_rate: float
    batch_size: int
    buffer_size: int
    tau: float
    gamma: float
    learning_starts: int
    policy_layers: tuple[int, ...]
    critic_layers: tuple[int, ...]
    workers: int
    backend: Literal["sb3", "sbx"]  # the SAC implementation (ahmpc.agents.sac)
    device: Literal["auto", "cpu", "cuda"]  # auto: the GPU when the backend sees one

    def validate(self, key: str) -> None:
        check(len(self.seeds) > 0, f"{key}.seeds", "a non-empty list", list(self.seeds))
        for name in ("total_steps", "eval_every", "batch_size", "buffer_size", "workers"):
            check(getattr(self, name) >= 1, f"{key}.{name}", ">= 1", getattr(self, name))
        check(self.learning_rate > 0, f"{key}.learning_rate", "> 0", self.learning_rate)
        check(0 < self.tau <= 1, f"{key}.tau", "in (0, 1]", self.tau)
        check(0 < self.gamma < 1, f"{key}.gamma", "in (0, 1)", self.gamma)
        check(self.learning_starts >= 0, f"{key}.learning_starts", ">= 0", self.learning_starts)
        check(self.learning_starts < self.total_steps, f"{key}.learning_starts",
              f"< total_steps = {self.total_steps} (else no gradient step is taken)", self.learning_starts)
        check(self.batch_size <= self.buffer_size, f"{key}.batch_size", f"<= buffer_size = {self.buffer_size}",
              self.batch_size)
        check(all(s >= 0 for s in self.seeds), f"{key}.seeds", "seeds >= 0", list(self.seeds))
        check(len(set(self.seeds)) == len(self.seeds), f"{key}.seeds", "without duplicates", list(self.seeds))
        for name in ("policy_layers", "critic_layers"):
            layers = getattr(self, name)
            check(len(layers) > 0 and all(n >= 1 for n in layers), f"{key}.{name}",
                  "a non-empty list of layer widths >= 1", list(layers))


# what a learned horizon policy can observe besides the plant's observation and its last input
# (ahmpc.envs.horizon.HorizonEnv): t / t_max, the last solve's predicted cost, its terminal value
# V(z(x_N)), iterative deepening's decrease margin of that solve, the obstacles as projected at
# the longest horizon (collision avoidance only)
LearnerObservation = Literal["time", "predicted_cost", "terminal_value", "decrease_margin", "obstacles"]


@dataclass(frozen=True)
class LearnerConfig:
    """How the horizon policy is learned (stage ``train_horizon_policy``, :mod:`ahmpc.train`) and acts.

    ``checkpoint``: the model kept, the checkpoint of the best validation mean (every
    ``sac.eval_every`` steps, step 0 included) or the last one. ``action``: ``absolute`` maps the
    action to ``[1, N_max]`` (paper eq. 9), ``residual`` to ``clip(N* + round(delta a), 1, N_max)``
    around the best fixed horizon ``N*`` (chosen on validation) with the actor's mean layer
    started at zero (both SAC); ``grid`` is a categorical choice among ``collect.horizons``,
    learned by PPO (section ``ppo``; SAC has no discrete actions). ``hold``: steps a chosen horizon is kept (one decision per ``hold`` steps).
    ``change_penalty``: training-reward cost per unit of ``|N_t - N_{t-1}|`` (never in the
    recorded costs). ``previous_N``: ``N_{t-1} / N_max`` in the observation. ``observations``:
    see :data:`LearnerObservation`; ``margin_alpha`` the decrease factor of the margin.
    ``normalize``: running observation and reward normalisation (SB3's ``VecNormalize``).
    ``value_function``: ``joint`` (refitted under the agent) or ``frozen`` (the ``N*``
    collection's, replicate ``seed mod collect.replicates``). ``buffer``: with joint refits, ``keep`` every transition or
    ``prune`` those made under an older value function. ``recipe``: what the stages
    ``train_horizon_policy`` and ``evaluate_horizon_policy`` use, ``screened`` these options
    overridden by the recipe the stage ``learner_ablations`` chose on the validation set
    (:mod:`ahmpc.stages.recipe`), or ``defaults`` these options as they are (the screen itself always
    varies these).
    """

    checkpoint: Literal["validation", "last"]
    action: Literal["absolute", "residual", "grid"]
    delta: float
    hold: int
    change_penalty: float
    previous_N: bool
    observations: tuple[LearnerObservation, ...]
    margin_alpha: float
    normalize: bool
    value_function: Literal["joint", "frozen"]
    buffer: Literal["keep", "prune"]
    recipe: Literal["screened", "defaults"]

    def validate(self, key: str) -> None:
        check(self.delta > 0, f"{key}.delta", "> 0", self.delta)
        check(self.hold >= 1, f"{key}.hold", ">= 1", self.hold)
        check(self.change_penalty >= 0, f"{key}.change_penalty", ">= 0", self.change_penalty)
        check(0 < self.margin_alpha <= 1, f"{key}.margin_alpha", "in (0, 1]", self.margin_alpha)
        check(len(set(self.observations)) == len(self.observations), f"{key}.observations", "without duplicates",
              list(self.observations))

    @property
    def algorithm(self) -> str:
        """What learns the policy: ``ppo`` for the categorical ``grid`` action, else ``sac``."""
        return "ppo" if self.action == "grid" else "sac"

    @property
    def needs_best_fixed(self) -> bool:
        """Whether training needs ``N*`` (the residual action or the frozen value function)."""
        return self.action == "residual" or self.value_function == "frozen"


@dataclass(frozen=True)
class PPOConfig:
    """PPO of the categorical horizon policy (``learner.action: grid``, :mod:`ahmpc.agents.ppo`),
    stable-baselines3's; learning rate, discount, layer widths, seeds, steps and checkpoints are
    ``sac``'s (``policy_layers`` the policy's, ``critic_layers`` the value network's)."""

    n_steps: int  # environment steps per rollout (one update per rollout)
    batch_size: int  # minibatch of an update's gradient steps
    n_epochs: int  # passes over a rollout per update
    gae_lambda: float
    clip_range: float
    ent_coef: float

    def validate(self, key: str) -> None:
        for name in ("n_steps", "batch_size", "n_epochs"):
            check(getattr(self, name) >= 1, f"{key}.{name}", ">= 1", getattr(self, name))
        check(self.batch_size <= self.n_steps, f"{key}.batch_size", f"<= n_steps = {self.n_steps}", self.batch_size)
        check(0 < self.gae_lambda <= 1, f"{key}.gae_lambda", "in (0, 1]", self.gae_lambda)
        check(self.clip_range > 0, f"{key}.clip_range", "> 0", self.clip_range)
        check(self.ent_coef >= 0, f"{key}.ent_coef", ">= 0", self.ent_coef)


@dataclass(frozen=True)
class EpisodeSetConfig:
    """One stored episode set (params sections ``validation``, ``test``, ``evaluation``): its
    size and the root seed of its own stream (``ahmpc.rollout.episode_sets.draw_episode_set``)."""

    episodes: int
    seed: int

    def validate(self, key: str) -> None:
        check(self.episodes >= 1, f"{key}.episodes", ">= 1", self.episodes)
        check(self.seed >= 0, f"{key}.seed", ">= 0", self.seed)


TestConfig = EpisodeSetConfig  # the name of the test set's section class before the three sets


@dataclass(frozen=True)
class RecordingsConfig:
    """What the evaluations record besides their tables."""

    rerun: bool  # one rerun recording per test-set episode (never for validation/evaluation: disk)


@dataclass(frozen=True)
class StatisticsConfig:
    """The bootstrap behind every interval of the report (:mod:`ahmpc.analysis.intervals`)."""

    seed: int
    reps: int  # bootstrap resamples
    confidence: float  # interval level

    def validate(self, key: str) -> None:
        check(self.seed >= 0, f"{key}.seed", ">= 0", self.seed)
        check(self.reps >= 10, f"{key}.reps", ">= 10", self.reps)
        check(0 < self.confidence < 1, f"{key}.confidence", "in (0, 1)", self.confidence)


@dataclass(frozen=True)
class IterativeDeepeningConfig:
    """Krener's iterative deepening (:class:`ahmpc.agents.baselines.IterativeDeepening`)."""

    horizons: tuple[int, ...]  # the grid, tried in increasing order
    alpha: float  # decrease factor of the Lyapunov-type test
    vf_horizons: tuple[int, ...]  # candidates: the value function of which collected horizon (chosen on validation)

    def validate(self, key: str) -> None:
        check(len(self.horizons) > 0 and all(b > a for a, b in zip(self.horizons, self.horizons[1:])),
              f"{key}.horizons", "a non-empty strictly increasing list", list(self.horizons))
        check(0 < self.alpha <= 1, f"{key}.alpha", "in (0, 1]", self.alpha)
        check(len(self.vf_horizons) > 0, f"{key}.vf_horizons", "a non-empty list", list(self.vf_horizons))


@dataclass(frozen=True)
class SupervisedConfig:
    """Gardezi and Hasan's supervised horizon predictor (:mod:`ahmpc.agents.baselines`)."""

    horizons: tuple[int, ...]  # the label grid; its largest is the reference horizon and behaviour policy
    tol: float  # label: smallest N whose u0 is within tol (scaled inf-norm) of the reference's
    episodes: int  # labelling episodes, from their own stream (seed_sequence(seed, "supervised", system))
    seed: int  # labelling episodes and the regressor's initialisation
    hidden: tuple[int, ...]
    max_iter: int

    def validate(self, key: str) -> None:
        check(len(self.horizons) > 0 and all(b > a for a, b in zip(self.horizons, self.horizons[1:])),
              f"{key}.horizons", "a non-empty strictly increasing list", list(self.horizons))
        check(self.tol >= 0, f"{key}.tol", ">= 0", self.tol)
        for name in ("episodes", "max_iter"):
            check(getattr(self, name) >= 1, f"{key}.{name}", ">= 1", getattr(self, name))
        check(self.seed >= 0, f"{key}.seed", ">= 0", self.seed)
        check(len(self.hidden) > 0 and all(n >= 1 for n in self.hidden), f"{key}.hidden",
              "a non-empty list of layer widths >= 1", list(self.hidden))


@dataclass(frozen=True)
class BaselinesConfig:
    """The related-work horizon policies (stages ``train_supervised_predictor``, ``evaluate_baselines``).

    Both run with the value functions of the collection replicates (one run per replicate):
    iterative deepening with those of the ``vf_horizons`` candidate chosen on the validation
    set, the supervised predictor with those of its reference horizon ``max(horizons)``."""

    iterative_deepening: IterativeDeepeningConfig
    supervised: SupervisedConfig


@dataclass(frozen=True)
class RolloutConfig:
    """Rollout policy improvement over the best fixed horizon (:mod:`ahmpc.agents.headroom`)."""

    horizons: tuple[int, ...]  # candidates at each decision (the best fixed horizon is always one)
    hold: int  # steps a chosen horizon is kept before the next decision (1: every step)
    sets: tuple[str, ...]  # episode sets it is scored on

    def validate(self, key: str) -> None:
        check(len(self.horizons) > 0 and all(b > a for a, b in zip(self.horizons, self.horizons[1:])),
              f"{key}.horizons", "a non-empty strictly increasing list", list(self.horizons))
        check(self.hold >= 1, f"{key}.hold", ">= 1", self.hold)
        check(len(self.sets) > 0 and set(self.sets) <= set(EPISODE_SETS) - {"validation"}, f"{key}.sets",
              f"a non-empty list of {[s for s in EPISODE_SETS if s != 'validation']}", list(self.sets))


@dataclass(frozen=True)
class HeadroomConfig:
    """What a horizon policy could gain without learning (stage ``evaluate_headroom``): the best
    (horizon, value-function source) pair, chosen on validation over ``collect.horizons`` squared,
    and the rollout bound over the best fixed horizon."""

    rollout: RolloutConfig


@dataclass(frozen=True)
class WorkersConfig:
    """Where a stage's jobs run (``ahmpc.runtime.pool.run_pool``); never changes a result.

    ``process``: a local pool of ``collect.workers`` / ``sac.workers`` processes. ``ray``: every
    job is a Ray task (one CPU, one thread) on the cluster at ``RAY_ADDRESS``, or on a local
    Ray instance when that is unset (``docs/cluster.md``).
    """

    backend: Literal["process", "ray"]


@dataclass(frozen=True)
class Ablation:
    """One design choice that a stage varies, the one place an ablation is declared (its variants
    are the list ``ablations.<option>`` of ``params.yaml``): of the unicycle MPC (stage
    ``ablations``) or of the horizon policy's learner (stage ``learner_ablations``, both systems).

    The fields of :class:`AblationsConfig`, the variant configurations
    (``ahmpc.stages.ablations.variant_config``), the defaults and titles of the report's
    table (``ahmpc.analysis.statistics``) all derive from :data:`ABLATIONS`.
    """

    option: str  # the list of variants in params.yaml's section ablations
    label: str  # its name in the records (column ``ablation``)
    path: str  # the params.yaml key a variant sets (its default: the value there)
    title: str  # what the report's table and figure call it
    uses_value_function: bool  # scored with a value function learned for the variant; else
    #                            without one, so that only the NLP's solution differs
    stage: str = "ablations"  # the stage that scores it: ablations (MPC design) or learner_ablations


LEARNER_ABLATIONS = "learner_ablations"  # the stage of the learner's options
# the ablations, in the order of the report's table
ABLATIONS = (
    Ablation("solvers", "solver", "mpc.collision_avoidance.solver", "NLP solver, without value function", False),
    Ablation("starts", "starts", "mpc.collision_avoidance.starts", "Initial guesses per solve, without value function",
             False),
    Ablation("vf_features", "vf_features", "collision_avoidance.vf_features", "Value-function features z", True),
    Ablation("vf_anchor", "vf_anchor", "collision_avoidance.vf_anchor",
             "Linear term of the position relative to the reference", True),
    Ablation("structure", "structure", "value_function.structure", "Structure of P", True),
    Ablation("fit_mode", "fit_mode", "value_function.fit_mode", "Fit during collection", True),
    Ablation("polyak", "polyak", "value_function.polyak", "Polyak rate of the refits", True),
    Ablation("violation", "violation", "value_function.violation", "Targets after a violation", True),
    Ablation("lower_bound", "lower_bound", "value_function.lower_bound", "Lower bound of V", True),
    # the learner's options: each variant trains ablations.learner_seeds SAC runs and is scored by
    # its kept checkpoint's validation episodes
    *(Ablation(f"learner_{name}", f"learner_{name}", path, title, True, LEARNER_ABLATIONS) for name, path, title in (
        ("checkpoint", "learner.checkpoint", "Checkpoint kept"),
        ("action", "learner.action", "Action: absolute horizon, residual around N*, or categorical on the grid"),
        ("hold", "learner.hold", "Steps a chosen horizon is held"),
        ("change_penalty", "learner.change_penalty", "Training penalty on a change of horizon"),
        ("previous_N", "learner.previous_N", "Previous horizon in the observation"),
        ("observations", "learner.observations", "Decision-relevant observations"),
        ("normalize", "learner.normalize", "Observation and reward normalisation"),
        ("value_function", "learner.value_function", "Terminal value function during training"),
        ("buffer", "learner.buffer", "Replay buffer under joint refits"),
        ("total_steps", "sac.total_steps", "Training steps"))),
)
ABLATION_OPTIONS = tuple(a.option for a in ABLATIONS)
def ablations_of(stage: str) -> tuple[Ablation, ...]:
    """The ablations the stage ``stage`` scores (``ablations`` or ``learner_ablations``)."""
    return tuple(a for a in ABLATIONS if a.stage == stage)


# the ablations (as the records label them) of MPC options, compared without a value function
ABLATIONS_WITHOUT_VALUE_FUNCTION = tuple(a.label for a in ABLATIONS if not a.uses_value_function)


def ablation_named(label: str) -> Ablation:
    """The ablation named ``label`` in the records."""
    for a in ABLATIONS:
        if a.label == label:
            return a
    raise ValueError(f"unknown ablation {label!r}; expected one of {[a.label for a in ABLATIONS]}")


def value_at(obj: Any, path: str) -> Any:
    """The value of the dotted params key ``path`` in a config (``value_at(cfg, "mpc.gamma")``)."""
    for name in path.split("."):
        obj = getattr(obj, name)
    return obj


def replaced_at(obj: Any, path: str, value: Any) -> Any:
    """A copy of the config ``obj`` with the dotted params key ``path`` set to ``value``."""
    head, _, rest = path.partition(".")
    return dataclasses.replace(obj, **{head: replaced_at(getattr(obj, head), rest, value) if rest else value})


@dataclass(frozen=True)
class Config:
    """The whole ``params.yaml``."""

    cart_pendulum: CartPendulumConfig
    collision_avoidance: CollisionAvoidanceConfig
    mpc: MPCConfig
    value_function: ValueFunctionConfig
    collect: CollectConfig
    horizon_policy: HorizonPolicyConfig
    sac: SACConfig
    ppo: PPOConfig
    learner: LearnerConfig
    validation: EpisodeSetConfig
    test: EpisodeSetConfig
    evaluation: EpisodeSetConfig
    recordings: RecordingsConfig
    ablations: AblationsConfig
    workers: WorkersConfig
    statistics: StatisticsConfig
    baselines: BaselinesConfig
    headroom: HeadroomConfig

    def system(self, name: str) -> CartPendulumConfig | CollisionAvoidanceConfig:
        check(name in SYSTEMS, "system", f"one of {SYSTEMS}", name)
        return getattr(self, name)

    def episode_set(self, name: str) -> EpisodeSetConfig:
        """The params section of the episode set ``name`` (one of ``EPISODE_SETS``)."""
        check(name in EPISODE_SETS, "episode set", f"one of {EPISODE_SETS}", name)
        return getattr(self, name)

    def validate(self, key: str) -> None:
        seen: dict[int, str] = {}
        for name in EPISODE_SETS:  # each set its own stream: distinct root seeds
            seed = self.episode_set(name).seed
            check(seed not in seen, f"{name}.seed", f"distinct from {seen.get(seed)}.seed", seed)
            seen[seed] = name
        check(all(1 <= N <= self.mpc.horizon_max for N in self.collect.horizons), "collect.horizons",
              f"horizons in [1, mpc.horizon_max={self.mpc.horizon_max}]", list(self.collect.horizons))
        check(all(1 <= N <= self.mpc.horizon_max for N in self.ablations.horizons), "ablations.horizons",
              f"horizons in [1, mpc.horizon_max={self.mpc.horizon_max}]", list(self.ablations.horizons))
        for key, grid in (("baselines.iterative_deepening.horizons", self.baselines.iterative_deepening.horizons),
                          ("baselines.supervised.horizons", self.baselines.supervised.horizons),
                          ("headroom.rollout.horizons", self.headroom.rollout.horizons)):
            check(all(1 <= N <= self.mpc.horizon_max for N in grid), key,
                  f"horizons in [1, mpc.horizon_max={self.mpc.horizon_max}]", list(grid))
        for a in ablations_of(LEARNER_ABLATIONS):  # every learner variant a valid configuration
            for v in getattr(self.ablations, a.option):
                variant = replaced_at(self, a.path, v)
                for section in ("learner", "sac"):
                    getattr(variant, section).validate(f"ablations.{a.option} ({v!r}): {section}")
        for key, needed in (("baselines.iterative_deepening.vf_horizons", self.baselines.iterative_deepening.vf_horizons),
                            ("baselines.supervised.horizons", self.baselines.supervised.horizons[-1:])):
            check(all(N in self.collect.horizons for N in needed), key,
                  f"horizons whose value functions are collected (collect.horizons = {list(self.collect.horizons)})",
                  list(needed))


@dataclass(frozen=True)
class _AblationsSettings:
    """How the stage ``ablations`` scores the variants (the section's keys besides the options)."""

    horizons: tuple[int, ...]  # fixed horizons each variant is scored at
    steps: int  # closed-loop steps of value-function data per (variant, horizon)
    replicates: int  # independent collections per (variant, horizon), seeded as collect.replicates
    episode_set: Literal["validation", "test", "evaluation"]  # stored episodes the variants are scored on
    learner_seeds: tuple[int, ...]  # SAC seeds per learner variant (stage learner_ablations)

    def validate(self, key: str) -> None:
        for name in ("horizons", "learner_seeds", *ABLATION_OPTIONS):
            values = list(getattr(self, name))
            check(len(values) > 0, f"{key}.{name}", "a non-empty list", values)
            check(len(set(values)) == len(values), f"{key}.{name}", "without duplicates", values)
        check(self.steps >= 1, f"{key}.steps", ">= 1", self.steps)
        check(self.replicates >= 1, f"{key}.replicates", ">= 1", self.replicates)
        check(all(0 < r <= 1 for r in self.polyak), f"{key}.polyak", "rates in (0, 1]", list(self.polyak))
        check(all(n >= 1 for n in self.starts), f"{key}.starts", "counts >= 1", list(self.starts))


def _type_at(path: str) -> Any:
    """The type of the dotted params key ``path`` (``Config``'s own hints, ablations aside: they
    are being defined)."""
    tp: Any = Config
    for i, name in enumerate(path.split(".")):
        tp = typing.get_type_hints(tp, localns={"AblationsConfig": None} if i == 0 else None)[name]
    return tp


# Design choices of the unicycle MPC whose effect the stage ``ablations`` measures: the settings
# above and, per ablation of ABLATIONS, the list of its variants (of the type of its params key).
AblationsConfig = dataclasses.make_dataclass(
    "AblationsConfig", [(a.option, tuple[_type_at(a.path), ...]) for a in ABLATIONS], bases=(_AblationsSettings,),
    frozen=True, namespace={"__module__": __name__,
                            "__doc__": "Design choices of the unicycle MPC whose effect the stage ``ablations`` "
                                       "measures: the variants of each option of :data:`ABLATIONS`, varied one "
                                       "at a time from the defaults."})


def with_solver_options(cfg: Config, systems: Iterable[str], **changes: Any) -> Config:
    """``cfg`` with the MPC solver options ``changes`` (e.g. ``jit=True``) set for ``systems``."""
    mpc = dataclasses.replace(cfg.mpc, **{s: dataclasses.replace(getattr(cfg.mpc, s), **changes) for s in systems})
    return dataclasses.replace(cfg, mpc=mpc)


def _build(cls: type, data: Any, key: str) -> Any:
    """Build dataclass ``cls`` from ``data`` with exact key and type checks."""
    if not isinstance(data, dict):
        raise ConfigError(f"'{key or '<root>'}' must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f"unknown key '{_join(key, unknown[0])}' (expected one of {names})")
    missing = [n for n in names if n not in data]
    if missing:
        raise ConfigError(f"missing key '{_join(key, missing[0])}'")
    values = {n: _coerce(hints[n], data[n], _join(key, n)) for n in names}
    obj = cls(**values)
    if hasattr(obj, "validate"):
        obj.validate(key)
    return obj


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key)
    if origin is Literal:
        allowed = typing.get_args(tp)
        check(value in allowed, key, f"one of {list(allowed)}", value)
        return value
    if origin is tuple:
        (inner, _ellipsis) = typing.get_args(tp)
        check(isinstance(value, list), key, "a list", value)
        return tuple(_coerce(inner, v, f"{key}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        check(isinstance(value, bool), key, "true or false", value)
        return value
    if tp is int:
        check(isinstance(value, int) and not isinstance(value, bool), key, "an integer", value)
        return value
    if tp is float:
        check(isinstance(value, (int, float)) and not isinstance(value, bool), key, "a number", value)
        check(math.isfinite(float(value)), key, "finite", value)
        return float(value)
    if tp is str:
        check(isinstance(value, str), key, "a string", value)
        return value
    raise TypeError(f"unsupported config type {tp!r} at {key}")  # programming error


def config_from_dict(data: dict, source: str | None = None) -> Config:
    """Build and validate a :class:`Config` from a parsed params file named ``source``."""
    try:
        return _build(Config, data, "")
    except ConfigError as exc:
        if source is None:
            raise
        raise ConfigError(f"{source}: {exc}") from None


class _StrictLoader(yaml.SafeLoader):
    """YAML loader that refuses a key given twice in one mapping (plain YAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise ConfigError(f"duplicate key '{key}' (line {seen[key]} and line {key_node.start_mark.line + 1})")
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file strictly (duplicate keys are errors); :class:`ConfigError` names the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"params file not found: {path}")
    try:
        with path.open() as fh:
            return yaml.load(fh, Loader=_StrictLoader)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark else ""
        raise ConfigError(f"{path}: not valid YAML{where}: {getattr(exc, 'problem', None) or exc}") from None


def default_params_path() -> Path:
    """``params.yaml`` of the working directory if there is one, else the package's copy."""
    return Path(PARAMS_FILE) if Path(PARAMS_FILE).is_file() else DEFAULT_PARAMS


def load_config(path: str | Path | None = None) -> Config:
    """Load a params file strictly (default: :func:`default_params_path`); :class:`ConfigError`
    names the file and the bad key."""
    path = default_params_path() if path is None else Path(path)
    return config_from_dict(read_yaml(path), str(path))


def to_dict(obj: Any) -> Any:
    """Plain-data view of a config (for provenance files)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


def main(argv: list[str] | None = None) -> int:
    """``python -m ahmpc.config --check [--params FILE]``: exit 0 if the file is a valid config."""
    p = argparse.ArgumentParser(prog="python -m ahmpc.config", description="Check a params file strictly.")
    p.add_argument("--check", action="store_true", required=True, help="validate the params file and exit")
    p.add_argument("--params", default=PARAMS_FILE, help=f"params file (default: {PARAMS_FILE})")
    args = p.parse_args(argv)
    try:
        load_config(args.params)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.params}: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
