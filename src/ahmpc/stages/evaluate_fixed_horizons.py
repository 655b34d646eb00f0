"""Stage ``evaluate_fixed_horizons``: every fixed horizon on every episode set, with the value
function of every collection replicate and without one.

Reads the stored episode sets (``validation``, ``test``, ``evaluation``) and
``models/<system>/fixed/r<r>/N<N>/value_function.json`` (all checked before anything is written).
A job is (set, horizon, replicate) with the value function, or (set, horizon) without one (a
fixed horizon without value function is one deterministic run: ``replicate = -1``). Writes
``reports/eval/<system>_fixed_steps.parquet`` (one row per step of the sets the analysis reads, :func:`ahmpc.rollout.records.step_sets`; every set's in ``data/``), rerun recordings of the test-set
episodes under ``data/recordings/<system>/fixed/`` (the folder is swapped in whole) and
``reports/eval/<system>_fixed_episodes.csv`` (one row per episode; columns ``set`` and
``replicate``). Finished jobs are kept in ``data/eval/<system>/fixed_jobs.partial/`` and not
rerun after an interruption (same config, inputs and code).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from ahmpc.agents import FixedHorizon
from ahmpc.config import Config
from ahmpc.rollout.jobs import evaluate_job
from ahmpc.rollout.records import fixed_labels
from ahmpc.runtime.cli import cli, start
from ahmpc.runtime.pool import scratch_job
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import run_evaluation
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import read_episode_sets, read_value_functions


def _evaluate(folder: Path, cfg: Config, system: str, N: int, replicate: int, episode_set: str, episodes: list,
              record: bool, inputs: Path):
    vf_path = inputs / "value_function.json"
    use_vf = replicate >= 0
    return evaluate_job(cfg, system, FixedHorizon(N), str(vf_path) if use_vf else None, use_vf, episodes,
                        fixed_labels(N, replicate, episode_set), str(folder) if record else None,
                        progress=f"{system} {episode_set} N={N} replicate={replicate}")


_job = partial(scratch_job, _evaluate)  # one pool job: _evaluate in scratch folders


def evaluation_jobs(cfg: Config, records, system: str, sets: dict[str, list]) -> tuple[list, list[Path]]:
    """The ``(name, job)`` pairs of ``system`` on the episode sets ``sets`` (name -> episodes), in
    the order the stage runs them, and the value-function files they read (checked first)."""
    vfs, inputs = read_value_functions(cfg, records, system, cfg.collect.horizons)
    jobs = []
    for name, episodes in sets.items():
        record = cfg.recordings.rerun and name == "test"
        for N in sorted(cfg.collect.horizons, reverse=True):
            for r in [*range(cfg.collect.replicates), -1]:  # -1: without value function
                job = (cfg, system, N, r, name, episodes, record, vfs[N, r] if r >= 0 else {})
                jobs.append((f"{name}/N{N}/{f'r{r}' if r >= 0 else 'novf'}", job))
    return jobs, inputs


def main(argv: list[str] | None = None) -> None:
    args, cfg, records = start(__doc__, "one", argv)
    sets, inputs = read_episode_sets(cfg, args.root, args.system)
    jobs, vf_files = evaluation_jobs(cfg, records, args.system, sets)
    inputs += vf_files
    with Timer(args.root, f"evaluate_fixed_horizons_{args.system}"):
        stamp = fingerprint(cfg, inputs, "evaluate_fixed_horizons")
        eps = run_evaluation(records, "fixed", {args.system: jobs}, _job, cfg.collect.workers,
                             f"evaluate {args.system}", cfg.workers.backend, stamp)[args.system]
        summary = eps.groupby(["set", "policy", "vf"], sort=False)[["performance", "computation", "constraint",
                                                                    "total"]].mean()
        print(summary.to_string())


if __name__ == "__main__":
    cli(main)
