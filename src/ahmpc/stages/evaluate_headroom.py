"""Stage ``evaluate_headroom``: what a horizon policy could gain over the best fixed horizon, without learning.

* *value-function matrix* (validation set): every fixed horizon ``N`` of ``collect.horizons``
  with the value function of every collection horizon ``M`` (replicate ``r`` of ``M``'s
  collection with episode runs paired by replicate). The diagonal ``M = N`` is the fixed
  horizons' own records (stage ``evaluate_fixed_horizons``), so only ``M != N`` runs here. It
  separates a better terminal cost from a better horizon. The pair with the lowest mean
  validation total (ties: the shorter ``N``, its own value function, the shorter ``M``) is the
  baseline ``best vf pair``, scored on the test and evaluation sets; the matrix of means goes to
  ``reports/headroom/<system>_vf_matrix.csv`` and the choice to ``<system>_choice.json``.
* *rollout* (:class:`ahmpc.agents.headroom.RolloutImprovement`) over the best fixed horizon
  ``N*``, chosen on validation by the results page's own rule
  (:func:`ahmpc.analysis.intervals.best_fixed_horizon`), with ``N*``'s value functions, on
  ``headroom.rollout.sets``. It simulates the true plant: a privileged bound, not a policy a
  controller could run. Its episode rows carry ``simulated_steps``.

Rows like every evaluation's (kind ``headroom``; ``N_fixed`` the horizon, ``vf_N`` the value
function's): ``reports/eval/<system>_headroom_steps.parquet`` (one row per step of the sets the analysis reads, :func:`ahmpc.rollout.records.step_sets`; every set's in ``data/``), ``reports/eval/<system>_headroom_episodes.csv``,
recordings of the test-set episodes under ``data/recordings/<system>/headroom``. Resumable per
job (:class:`ahmpc.runtime.resume.KeptJobs`).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import pandas as pd

from ahmpc.config import Config
from ahmpc.rollout.records import (BEST_VF_PAIR, HEADROOM, ROLLOUT, VF_PAIR, headroom_labels, load_episodes)
from ahmpc.runtime.cli import InputError, cli, start
from ahmpc.runtime.files import atomic_file, write_json
from ahmpc.runtime.pool import scratch_job
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import KeptJobs
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import read_episode_sets, read_value_functions


def _evaluate(folder: Path, cfg: Config, system: str, policy: str, N: int, vf_N: int, replicate: int,
              episode_set: str, episodes: list, record: bool, inputs: Path):
    from ahmpc.agents import FixedHorizon
    from ahmpc.agents.headroom import RolloutImprovement
    from ahmpc.rollout.jobs import evaluate_job

    bound: list = []

    def rollout(env):
        bound.append(RolloutImprovement(env, N, cfg.headroom.rollout.horizons, cfg.headroom.rollout.hold))
        return bound[0]

    steps, eps = evaluate_job(cfg, system, rollout if policy == ROLLOUT else FixedHorizon(N),
                              str(inputs / "value_function.json"), True, episodes,
                              headroom_labels(policy, N, vf_N, replicate, episode_set),
                              str(folder) if record else None,
                              progress=f"{system} {episode_set} {policy} N={N} (VF of N={vf_N}, replicate {replicate})")
    if bound:
        eps["simulated_steps"] = bound[0].episode_simulated_steps
    return steps, eps


_job = partial(scratch_job, _evaluate)  # one pool job: _evaluate in scratch folders


def vf_matrix(fixed_validation: pd.DataFrame, pairs_validation: pd.DataFrame) -> pd.DataFrame:
    """Mean validation total per (``N``, value function of ``vf_N``), the diagonal from the fixed
    horizons' own records; one row per pair, with the number of (replicate, episode) runs."""
    own = fixed_validation.assign(vf_N=fixed_validation.N_fixed)
    both = pd.concat([own, pairs_validation], ignore_index=True)
    out = both.groupby(["N_fixed", "vf_N"]).total.agg(["mean", "count"]).reset_index()
    return out.rename(columns={"N_fixed": "N", "mean": "validation_mean_total", "count": "runs"})


def best_pair(matrix: pd.DataFrame) -> tuple[int, int]:
    """The (``N``, ``vf_N``) of the lowest mean; ties: the shorter ``N``, its own value function,
    the shorter ``vf_N``."""
    key = matrix.assign(foreign=matrix.N != matrix.vf_N).sort_values(
        ["validation_mean_total", "N", "foreign", "vf_N"], kind="stable")
    return int(key.N.iloc[0]), int(key.vf_N.iloc[0])


def evaluation_jobs(cfg: Config, system: str, files: dict, sets: dict[str, list], policy: str, N: int, vf_N: int,
                    name: str) -> list[tuple[str, tuple]]:
    """The ``(name, job)`` pairs of ``policy`` at horizon ``N`` with the value functions of ``vf_N``
    on the set ``name`` of ``sets``, one per replicate; ``files`` maps ``(vf_N, replicate)`` to the
    job's files (:func:`ahmpc.stages.inputs.read_value_functions`)."""
    tag = f"{name}/{policy.replace(' ', '_')}/N{N}/vf{vf_N}"
    return [(f"{tag}/r{r}", (cfg, system, policy, N, vf_N, r, name, sets[name],
                             cfg.recordings.rerun and name == "test", files[vf_N, r]))
            for r in range(cfg.collect.replicates)]


def main(argv: list[str] | None = None) -> None:
    from ahmpc.analysis.intervals import best_fixed_horizon

    args, cfg, records = start(__doc__, "many", argv)
    grid, ro = tuple(cfg.collect.horizons), cfg.headroom.rollout
    sets, files, inputs, fixed_validation = {}, {}, [], {}
    for system in args.systems:
        sets[system], set_files = read_episode_sets(cfg, args.root, system)
        inputs += set_files
        vfs, vf_paths = read_value_functions(cfg, records, system, grid)
        files.update({(system, *key): f for key, f in vfs.items()})
        inputs += vf_paths
        table = records.episodes(system, "fixed")
        try:
            validation = load_episodes(args.root, system, kinds=("fixed",), episode_set="validation")
        except (FileNotFoundError, ValueError) as exc:
            raise InputError(f"{exc}") from None
        validation = validation[validation.vf & validation.N_fixed.isin(grid)]
        if set(validation.N_fixed) != set(grid):
            raise InputError(f"{table}: validation rows with value function for horizons "
                             f"{sorted(set(validation.N_fixed))}, expected {list(grid)}; "
                             f"run `dvc repro evaluate_fixed_horizons@{system}`")
        fixed_validation[system] = validation
        inputs.append(table)

    def job(system: str, policy: str, N: int, vf_N: int, name: str) -> list[tuple[str, tuple]]:
        return evaluation_jobs(cfg, system, {k[1:]: f for k, f in files.items() if k[0] == system}, sets[system],
                               policy, N, vf_N, name)

    with Timer(args.root, "evaluate_headroom"):
        kept = KeptJobs(records, HEADROOM, args.systems, fingerprint(cfg, inputs, "evaluate_headroom"))
        first = {s: [j for N in grid for M in grid if M != N for j in job(s, VF_PAIR, N, M, "validation")]
                 for s in args.systems}
        pairs = kept.run(first, _job, cfg.collect.workers, "evaluate headroom (value-function matrix, validation)",
                         cfg.workers.backend)
        second = {}
        for system in args.systems:
            matrix = vf_matrix(fixed_validation[system], pairs[system])
            N, M = best_pair(matrix)
            N_star = best_fixed_horizon(fixed_validation[system], run="replicate")
            with atomic_file(records.headroom_matrix(system)) as tmp:
                matrix.to_csv(tmp, index=False)
            write_json(records.headroom_choice(system), {
                "best_vf_pair": {"N": N, "vf_N": M}, "best_fixed_horizon": N_star, "chosen_on": "validation",
                "rollout": {"base_N": N_star, "horizons": list(ro.horizons), "hold": ro.hold, "sets": list(ro.sets)}})
            print(f"[evaluate_headroom] {system}: best pair N={N} with the value function of N={M}; "
                  f"rollout over N*={N_star}", flush=True)
            second[system] = ([j for name in ("test", "evaluation") for j in job(system, BEST_VF_PAIR, N, M, name)]
                              + [j for name in ro.sets for j in job(system, ROLLOUT, N_star, N_star, name)])
        # the rollout jobs (every step simulates the plant at every horizon) take most of the time
        kept.run(second, _job, cfg.collect.workers, "evaluate headroom", cfg.workers.backend,
                 first=lambda name: f"/{ROLLOUT.replace(' ', '_')}/" in name)
        for system, eps in kept.write().items():
            print(system)
            print(eps[eps.set != "validation"].groupby(["set", "policy", "N_fixed", "vf_N"])[
                ["total", "mean_N"]].mean().to_string())


if __name__ == "__main__":
    cli(main)
