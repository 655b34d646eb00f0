"""The study's records in one place: where they live, their columns, how they are read.

* :class:`Records`: the paths of ``data/`` and ``reports/`` under a project root (the folder
  holding ``dvc.yaml``), and :meth:`Records.find` to locate that root from anywhere inside it;
* the column schema of the evaluation records (step rows ``STEP_*``, episode rows
  ``EPISODE_*``, labels ``LABELS``) that :mod:`ahmpc.rollout.evaluate` writes;
* the loaders (:func:`load_episodes`, :func:`load_steps`, :func:`load_curve`,
  :func:`load_ablations`) that report, figures and notebooks read them with: the text-to-bool
  conversion of the flags is done here, once (:func:`as_bool`); a missing file raises a
  FileNotFoundError naming the stage that writes it (:func:`require`);
* policy labels: ``"N=<n>"`` for fixed horizons, ``RL`` for the learned policy
  (:func:`horizon_of`, :func:`policy_order`, :func:`recording_name`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from ahmpc.config import EPISODE_SETS, SYSTEMS
from ahmpc.errors import MissingInput

# ----------------------------------------------------------------------------- schema
# step rows (reports/eval/<system>_<kind>_steps.parquet, the sets of STEP_SETS; every set in
# data/eval/<system>/<kind>_steps.parquet): "t", STEP_SCALARS, x<i>, u<i>, the plant's
# OPTIONAL_STEP_COLUMNS, then the labels and "episode"
STEP_SCALARS = ("N", "stage_cost", "cost_performance", "cost_computation", "cost_constraint", "cost_total",
                "violation", "goal_reached", "solve_time_s", "iterations", "success", "fallback_used", "plan_reused")
OPTIONAL_STEP_COLUMNS = ("reference", "clearance", "goal_distance")  # cart_pendulum | collision_avoidance
# episode rows (reports/eval/<system>_<kind>_episodes.csv): labels, "episode", EPISODE_COLUMNS
EPISODE_COLUMNS = ("steps", "performance", "computation", "constraint", "total", "violation", "goal_reached",
                   "solver_failures", "fallback_used", "mean_solve_time_ms", "mean_N")
# labels every evaluation row carries (stages evaluate_fixed_horizons / evaluate_horizon_policy):
# "set" the episode set (validation | test | evaluation); a run is a value-function "replicate"
# (fixed horizons with their value function, 0..collect.replicates-1) or a SAC "seed" (RL); -1:
# not that kind of run (a fixed horizon's seed, RL's replicate, a fixed horizon without value
# function, which is one deterministic run whatever the replicate)
LABELS = ("policy", "kind", "N_fixed", "seed", "replicate", "set", "vf")
RUN = {"fixed": "replicate", "rl": "seed"}  # the column naming a policy's runs, per kind
STEP_FLAGS = ("vf", "violation", "goal_reached", "success", "fallback_used", "plan_reused")
EPISODE_FLAGS = ("vf", "violation", "goal_reached")  # episode "fallback_used" is a count
KINDS = ("fixed", "rl")  # what the paper's tables and figures read; the baselines are kind BASELINES
BASELINES = "baselines"
HEADROOM = "headroom"  # the best (horizon, value function) pair and the rollout bound (stage evaluate_headroom)
RL = "RL"
RL_STEP0 = "RL step 0"  # the learned policy's own untrained actor (its step-0 checkpoint), kind "rl"
ITERATIVE_DEEPENING, SUPERVISED, ORACLE = "iterative deepening", "supervised", "oracle"  # policy labels
VF_PAIR, BEST_VF_PAIR, ROLLOUT = "vf pair", "best vf pair", "rollout"  # policy labels of kind HEADROOM
# the episode sets whose step rows are kept in git, per kind (the rest: data/eval/, not in git):
# what figures, report and notebooks read (the learned horizons on the evaluation set: the report's diagnostics)
STEP_SETS = {"rl": ("test", "evaluation")}
DEFAULT_STEP_SETS = ("test",)


def step_sets(kind: str) -> tuple[str, ...]:
    """The episode sets of ``kind`` whose step rows :meth:`Records.steps` holds."""
    return STEP_SETS.get(kind, DEFAULT_STEP_SETS)


WRITER = {"fixed": "evaluate_fixed_horizons@{system}", "rl": "evaluate_horizon_policy", BASELINES: "evaluate_baselines",
          HEADROOM: "evaluate_headroom"}


def episode_summary(steps: pd.DataFrame) -> dict[str, Any]:
    """The episode row (``EPISODE_COLUMNS``) of one episode's step rows."""
    return {
        "steps": len(steps),
        "performance": float(steps.cost_performance.sum()),
        "computation": float(steps.cost_computation.sum()),
        "constraint": float(steps.cost_constraint.sum()),
        "total": float(steps.cost_total.sum()),
        "violation": bool(steps.violation.any()),
        "goal_reached": bool(steps.goal_reached.any()),
        "solver_failures": int((~steps.success.astype(bool)).sum()),
        "fallback_used": int(steps.fallback_used.sum()),
        "mean_solve_time_ms": float(1e3 * steps.solve_time_s.mean()),
        "mean_N": float(steps.N.mean()),
    }


def curve_row(step: int, gradient_steps: int, seed: int, episodes: pd.DataFrame, vf_fits: int,
              wall_s: float) -> dict[str, Any]:
    """One row of the training curve (``reports/rl/<system>_curve.csv``): the test-set episode
    rows ``episodes`` of the policy at environment step ``step``, averaged."""
    return {"step": int(step), "gradient_steps": int(gradient_steps), "seed": seed, "total": episodes.total.mean(),
            "performance": episodes.performance.mean(), "computation": episodes.computation.mean(),
            "constraint": episodes.constraint.mean(), "mean_N": episodes.mean_N.mean(),
            "violations": int(episodes.violation.sum()), "vf_fits": vf_fits, "wall_s": wall_s}


# ------------------------------------------------------------------------- policies
def fixed_labels(N: int, replicate: int = 0, episode_set: str = "test") -> dict[str, Any]:
    """``LABELS`` (without ``vf``) of the fixed horizon ``N``'s evaluation rows (value function of
    collection replicate ``replicate``; ``-1`` without value function) on ``episode_set``."""
    return {"policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": -1, "replicate": replicate,
            "set": episode_set}


def rl_labels(seed: int, episode_set: str = "test") -> dict[str, Any]:
    """``LABELS`` (without ``vf``) of the RL policy of run ``seed`` on ``episode_set``."""
    return {"policy": RL, "kind": "rl", "N_fixed": -1, "seed": seed, "replicate": -1, "set": episode_set}



def rl_step0_labels(seed: int, episode_set: str = "evaluation") -> dict[str, Any]:
    """``LABELS`` (without ``vf``) of run ``seed``'s step-0 checkpoint (the untrained actor) on ``episode_set``."""
    return {**rl_labels(seed, episode_set), "policy": RL_STEP0}


def baseline_labels(policy: str, vf_N: int, replicate: int, episode_set: str) -> dict[str, Any]:
    """``LABELS`` (without ``vf``, always true) of a baseline's rows, and ``vf_N``: it runs with the
    value function of collection replicate ``replicate`` of fixed horizon ``vf_N``."""
    return {"policy": policy, "kind": BASELINES, "N_fixed": -1, "seed": -1, "replicate": replicate,
            "set": episode_set, "vf_N": vf_N}


def headroom_labels(policy: str, N: int, vf_N: int, replicate: int, episode_set: str) -> dict[str, Any]:
    """``LABELS`` (without ``vf``, always true) of a headroom row: fixed horizon ``N`` (the base
    ``N*`` of the rollout) run with the value function of collection replicate ``replicate`` of
    fixed horizon ``vf_N``."""
    return {"policy": policy, "kind": HEADROOM, "N_fixed": N, "seed": -1, "replicate": replicate,
            "set": episode_set, "vf_N": vf_N}


def horizon_of(policy: str) -> int | None:
    """``'N=10'`` -> 10, ``'RL'`` -> None."""
    return int(policy.split("=", 1)[1]) if policy.startswith("N=") else None


def policy_order(policies: Iterable) -> list[str]:
    """Fixed horizons ascending, then RL (and anything else) last."""
    policies = list(dict.fromkeys(str(p) for p in policies))
    fixed = sorted((p for p in policies if horizon_of(p) is not None), key=horizon_of)
    return fixed + [p for p in policies if horizon_of(p) is None]


def recording_name(labels: dict[str, Any], episode: int) -> str:
    """File name of an episode's recording, e.g. ``N10_novf_ep03.rrd``, ``N10_vf_r1_ep03.rrd``,
    ``RL_vf_seed1_ep00.rrd``, ``iterative_deepening_vf_r0_ep00.rrd`` (no spaces; only test-set
    episodes are recorded, so the set is not named)."""
    tag = f"{labels.get('policy', 'policy')}_{'vf' if labels.get('vf') else 'novf'}".replace("=", "").replace(" ", "_")
    if labels.get("replicate", -1) >= 0:
        tag += f"_r{labels['replicate']}"
    if labels.get("seed", -1) >= 0:
        tag += f"_seed{labels['seed']}"
    return f"{tag}_ep{episode:02d}.rrd"


def as_bool(v: Any) -> bool:
    """A flag as written by pandas (bool) or read back from CSV/text (``'True'``, ``'1'``, ``1.0``)."""
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "1.0", "yes")
    if isinstance(v, float) and math.isnan(v):
        return False
    return bool(v)


def _typed(df: pd.DataFrame, flags: tuple[str, ...]) -> pd.DataFrame:
    for col in flags:
        if col in df:
            df[col] = df[col].map(as_bool).astype(bool)
    if "policy" in df:
        df["policy"] = df["policy"].astype(str)
    return df


# -------------------------------------------------------------------------- loaders
def require(path: Path, stage: str) -> Path:
    """``path`` if it exists, else a :class:`~ahmpc.errors.MissingInput` (a ``FileNotFoundError``)
    naming the stage that writes it."""
    path = Path(path)
    if not path.is_file():
        raise MissingInput(f"{path} not found: it is written by the pipeline stage `{stage}` "
                                f"(run `dvc repro {stage}`)")
    return path


def _of_set(df: pd.DataFrame, episode_set: str | None, path: Path) -> pd.DataFrame:
    if episode_set is None:
        return df
    if "set" not in df:
        raise ValueError(f"{path}: no column 'set' (written before the episode sets; rerun its stage)")
    return df[df["set"] == episode_set]


def load_episodes(root: str | Path, system: str, kinds: Iterable[str] = KINDS,
                  episode_set: str | None = "test") -> pd.DataFrame:
    """Episode rows of ``system`` (fixed horizons and RL by default) on ``episode_set`` (the test
    set by default, ``None``: every set) in one frame, flags as bool."""
    rec = Records(root)
    paths = [require(rec.episodes(system, k), WRITER[k].format(system=system)) for k in kinds]
    frames = [_of_set(pd.read_csv(p), episode_set, p) for p in paths]
    return _typed(pd.concat(frames, ignore_index=True), EPISODE_FLAGS)


def load_steps(root: str | Path, system: str, kinds: Iterable[str] = KINDS,
               episode_set: str | None = "test") -> pd.DataFrame:
    """Step rows of ``system`` (fixed horizons and RL by default) on ``episode_set`` (the test set
    by default, ``None``: every set) in one frame, flags as bool."""
    rec = Records(root)
    paths = [require(rec.steps(system, k), WRITER[k].format(system=system)) for k in kinds]
    frames = [_of_set(pd.read_parquet(p), episode_set, p) for p in paths]
    return _typed(pd.concat(frames, ignore_index=True), STEP_FLAGS)


def load_curve(root: str | Path, system: str) -> pd.DataFrame:
    """Test-set cost during SAC training, one row per (seed, evaluation step)."""
    return pd.read_csv(require(Records(root).training_curve(system), "train_horizon_policy"))


def load_ablations(root: str | Path, system: str = "collision_avoidance") -> pd.DataFrame:
    """Episode rows of the stage ``ablations``, flags as bool."""
    return _typed(pd.read_csv(require(Records(root).ablation_episodes(system), "ablations")), EPISODE_FLAGS)


def load_learner_ablations(root: str | Path, system: str) -> pd.DataFrame:
    """The episode rows of the stage ``learner_ablations`` for ``system`` (flags as bool)."""
    path = require(Records(root).learner_ablation_episodes(system), "learner_ablations")
    return _typed(pd.read_csv(path), EPISODE_FLAGS)


def load_timings(root: str | Path) -> list[dict[str, Any]]:
    """``{"stage", "wall_s", "floor_s", "ratio", "data"}`` of every stage's
    ``reports/timings/<stage>.json`` (unreadable files and the side files of interrupted runs
    skipped); ``wall_s`` includes the interrupted runs of a resumed stage (``wall_s_total``),
    ``floor_s`` and ``ratio`` are ``None`` where the file has no floor (:mod:`ahmpc.runtime.floor`),
    ``data`` is the whole file."""
    rows = []
    for path in sorted(Records(root).timings_dir.glob("*.json")):
        if path.name.endswith(".interrupted.json"):
            continue
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        wall = data.get("wall_s_total", data.get("wall_s", math.nan))
        if not isinstance(data, dict):
            continue
        rows.append({"stage": data.get("stage", path.stem), "wall_s": float(wall), "floor_s": data.get("floor_s"),
                     "ratio": data.get("ratio"), "data": data})
    return rows


def available(root: str | Path) -> dict[str, list[str]]:
    """Per system, which evaluation records exist under ``root`` (``'fixed'``, ``'rl'``)."""
    rec = Records(root)
    return {s: [k for k in KINDS if rec.episodes(s, k).is_file() and rec.steps(s, k).is_file()] for s in SYSTEMS}


def missing(root: str | Path, systems: Iterable[str] = SYSTEMS) -> list[str]:
    """One line per evaluation record that is not there, naming the stage that writes it."""
    rec = Records(root)
    out = []
    for s in systems:
        for k in KINDS:
            for path in (rec.episodes(s, k), rec.steps(s, k)):
                if not path.is_file():
                    out.append(f"{path.relative_to(rec.root)} (stage `{WRITER[k].format(system=s)}`)")
        if not rec.training_curve(s).is_file():
            out.append(f"{rec.training_curve(s).relative_to(rec.root)} (stage `train_horizon_policy`)")
    return out


@dataclass(frozen=True)
class Records:
    """Paths of the pipeline's records under ``root``."""

    root: Path

    # fixed locations under the root: attribute -> relative path
    FIXED = {"data": "data", "reports": "reports", "models": "models", "timings_dir": "reports/timings",
             "bench": "reports/bench/mpc.json", "figures_dir": "reports/figures",
             "metrics": "reports/metrics.json", "results_page": "reports/results.md"}

    def __init__(self, root: str | Path = "."):
        object.__setattr__(self, "root", Path(root))
        for name, relative in self.FIXED.items():
            object.__setattr__(self, name, self.root / relative)

    @classmethod
    def find(cls, start: str | Path = ".") -> "Records":
        """The records of the project containing ``start``: the nearest folder upwards holding
        ``dvc.yaml`` (so notebooks executed from ``notebooks/`` find the root themselves)."""
        start = Path(start).resolve()
        for folder in (start, *start.parents):
            if (folder / "dvc.yaml").is_file():
                return cls(folder)
        raise FileNotFoundError(f"no dvc.yaml in {start} or any parent folder: not inside an ahmpc project")

    # stored episode sets (stage make_episode_sets): validation | test | evaluation
    def episode_sets_dir(self, name: str) -> Path:
        if name not in EPISODE_SETS:
            raise ValueError(f"unknown episode set {name!r}; expected one of {EPISODE_SETS}")
        return self.data / "episode_sets" / name

    def episode_set(self, system: str, name: str) -> Path:
        return self.episode_sets_dir(name) / f"{system}.json"

    def test_set(self, system: str) -> Path:
        return self.episode_set(system, "test")

    # fixed-horizon data and value functions (stage collect_fixed_horizon)
    def fixed_dir(self, system: str) -> Path:
        return self.data / "fixed" / system

    @staticmethod
    def fixed_job(N: int, replicate: int = 0) -> str:
        """The folder of collection replicate ``replicate`` of horizon ``N`` under ``fixed_dir``."""
        return f"r{replicate}/N{N}"

    def fixed_horizon_dir(self, system: str, N: int, replicate: int = 0) -> Path:
        return self.fixed_dir(system) / self.fixed_job(N, replicate)

    def fixed_value_function(self, system: str, N: int, replicate: int = 0) -> Path:
        return self.fixed_horizon_dir(system, N, replicate) / "value_function.json"

    def collection_table(self, system: str) -> Path:
        return self.reports / "fixed" / f"{system}_collection.csv"

    # SAC runs (stage train_horizon_policy)
    def rl_dir(self, system: str) -> Path:
        return self.data / "rl" / system

    def rl_seed_dir(self, system: str, seed: int) -> Path:
        return self.rl_dir(system) / f"seed{seed}"

    def rl_model(self, system: str, seed: int) -> Path:
        """The SAC run's training state (actor, critics, optimisers; :func:`ahmpc.agents.sac.save_sac`)."""
        return self.rl_seed_dir(system, seed) / "model.safetensors"

    def training_curve(self, system: str) -> Path:
        return self.reports / "rl" / f"{system}_curve.csv"

    def training_summary(self, system: str) -> Path:
        return self.reports / "rl" / f"{system}_training.json"

    # evaluations (stages evaluate_fixed_horizons, evaluate_horizon_policy); kind: fixed | rl
    def steps(self, system: str, kind: str) -> Path:
        """The step rows of the sets :func:`step_sets` names (in git: what the analysis reads)."""
        return self.reports / "eval" / f"{system}_{kind}_steps.parquet"

    def all_steps(self, system: str, kind: str) -> Path:
        """The step rows of every set (scratch of the run that wrote them, in neither git nor DVC)."""
        return self.data / "eval" / system / f"{kind}_steps.parquet"

    def episodes(self, system: str, kind: str) -> Path:
        return self.reports / "eval" / f"{system}_{kind}_episodes.csv"

    def recordings(self, system: str, kind: str) -> Path:
        return self.data / "recordings" / system / kind

    def evaluation_jobs(self, system: str, kind: str) -> Path:
        """Where an evaluate stage keeps its finished jobs (``<this>.partial``, resumable)."""
        return self.data / "eval" / system / f"{kind}_jobs"

    # related-work baselines (stages train_supervised_predictor, evaluate_baselines)
    def baselines_dir(self, system: str) -> Path:
        return self.data / "baselines" / system

    def supervised_model(self, system: str) -> Path:
        return self.baselines_dir(system) / "supervised.safetensors"

    def supervised_labels(self, system: str) -> Path:
        return self.baselines_dir(system) / "labels.parquet"

    def supervised_summary(self, system: str) -> Path:
        return self.reports / "baselines" / f"{system}_supervised.json"

    def headroom_choice(self, system: str) -> Path:
        return self.reports / "headroom" / f"{system}_choice.json"

    def headroom_matrix(self, system: str) -> Path:
        return self.reports / "headroom" / f"{system}_vf_matrix.csv"

    def baseline_choice(self, system: str) -> Path:
        """Which value function iterative deepening runs with, chosen on validation (``evaluate_baselines``)."""
        return self.reports / "baselines" / f"{system}_choice.json"

    # ablations (stage ablations)
    def ablation_dir(self, system: str) -> Path:
        return self.data / "ablations" / system

    def learner_ablation_episodes(self, system: str) -> Path:
        """The learner's options (stage ``learner_ablations``): kept checkpoints' validation episodes."""
        return self.reports / "ablations" / f"{system}_learner_episodes.csv"

    def learner_runs(self) -> Path:
        """The learner's screen (stage ``learner_ablations``): every run's validation curve,
        checkpoint rows and summary, ``<system>/<configuration>/seed<s>/``."""
        return self.reports / "ablations" / "learner_runs"

    def learner_recipe(self, system: str) -> Path:
        """The learner's options chosen by the stage ``learner_ablations`` on the validation set (:mod:`ahmpc.stages.recipe`)."""
        return self.reports / "ablations" / f"{system}_learner_recipe.json"

    def ablation_episodes(self, system: str) -> Path:
        return self.reports / "ablations" / f"{system}_episodes.csv"

    # the study's small artifacts, in git beside the records (stage outputs with `cache: false`):
    # what the evaluate stages, the notebooks and `make recordings` read, so that a clone without
    # the DVC-cached data/ can rerun the test episodes (ahmpc.tools.recordings)
    def model_fixed_dir(self, system: str) -> Path:
        """The value function of every (replicate, horizon) of the collection, as under ``fixed_dir``."""
        return self.models / system / "fixed"

    def model_fixed_value_function(self, system: str, N: int, replicate: int = 0) -> Path:
        return self.model_fixed_dir(system) / self.fixed_job(N, replicate) / "value_function.json"

    def model_rl_dir(self, system: str) -> Path:
        return self.models / system / "rl"

    def model_rl_actor(self, system: str, seed: int) -> Path:
        """The SAC run's actor weights only (:func:`ahmpc.agents.sac.save_sac` with ``actor_only``)."""
        return self.model_rl_dir(system) / f"seed{seed}" / "actor.safetensors"

    def model_rl_value_function(self, system: str, seed: int) -> Path:
        return self.model_rl_dir(system) / f"seed{seed}" / "value_function.json"

    def model_rl_checkpoint(self, system: str, seed: int, checkpoint: str) -> Path:
        """The folder of a kept checkpoint of run ``seed`` (``chosen``: the seed's folder itself;
        ``step0``: its untrained actor), with ``actor.safetensors``, ``value_function.json`` and,
        if the run normalised its observations, ``normalization.json``."""
        folder = self.model_rl_dir(system) / f"seed{seed}"
        return folder if checkpoint == "chosen" else folder / checkpoint

    def model_rl_learner(self, system: str, seed: int) -> Path:
        """How run ``seed`` acts (``N*`` of a residual action) and which checkpoint it kept."""
        return self.model_rl_dir(system) / f"seed{seed}" / "learner.json"

    def validation_curve(self, system: str) -> Path:
        """Validation-set cost of every checkpoint of every seed (what the checkpoint is chosen on)."""
        return self.reports / "rl" / f"{system}_validation_curve.csv"

    def model_supervised(self, system: str) -> Path:
        return self.models / system / "supervised.safetensors"

    # stage wall times, benchmark, figures, results page
    def timing(self, stage: str) -> Path:
        return self.reports / "timings" / f"{stage}.json"

    def performance_profile(self, system: str) -> Path:
        return self.figures_dir / f"performance_profile_{system}.png"


