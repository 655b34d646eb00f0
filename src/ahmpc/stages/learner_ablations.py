"""Stage ``learner_ablations``: the learner's options, scored on stored episodes of both systems.

Every learner option of ``ablations`` in ``params.yaml`` (:data:`ahmpc.config.ABLATIONS` of
stage ``learner_ablations``: ``learner.<option>`` and ``sac.total_steps``) is varied alone from
the defaults of ``params.yaml``, as the stage ``ablations`` varies the MPC's design
(:func:`ahmpc.stages.ablations.variants`, :func:`~ahmpc.stages.ablations.variant_config`). Each
variant trains one SAC run per seed of ``ablations.learner_seeds`` exactly as the stage
``train_horizon_policy`` does (:func:`ahmpc.stages.train_horizon_policy.train_run`, its checkpoint
kept by the variant's ``learner.checkpoint``), without the test-set training curve. The run's
score is its kept checkpoint's episode rows on ``ablations.episode_set`` (the validation set:
design choices are made there, never on the test or evaluation episodes), cross-fitted: each
half of the episodes is scored at the checkpoint chosen on the other half
(:func:`ahmpc.train.screened_episodes`), so a rule that reads validation scores is not credited
with the best of its own noisy scores. A variant equal to the default is one configuration for
every option, trained once per (system, seed); so is a variant of ``learner.checkpoint`` alone
(the rule only picks which checkpoint is kept, never changes the training): it is scored from
its training configuration's checkpoints.

Every run's validation curve, checkpoint rows and summary are kept in
``reports/ablations/learner_runs/<system>/<configuration>/seed<s>/`` (in git); a finished run
is not retrained by a rerun with the same config, inputs and code
(:class:`~ahmpc.runtime.resume.Partial`, ``learner_runs.partial``).

Writes ``reports/ablations/<system>_learner_episodes.csv``: one row per option, variant, seed
and episode (columns ``ablation``, ``variant``, ``replicate`` (the SAC seed: a variant's seed
``s`` and the default's share the seed, so the comparison pairs them), ``N_fixed`` (-1) and the
usual episode record). The selection rule of every design choice scores them
(:func:`ahmpc.analysis.statistics.learner_recipe`: a variant replaces the default only if its
paired validation gain's interval is above 0), the same function the report's table uses; the
stage writes the chosen options to ``reports/ablations/<system>_learner_recipe.json``
(:func:`ahmpc.stages.recipe.recipe_document`), what ``train_horizon_policy`` trains with
``learner.recipe: screened``.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pandas as pd

from ahmpc.analysis.statistics import learner_recipe
from ahmpc.config import LEARNER_ABLATIONS, Config, replaced_at
from ahmpc.stages.recipe import recipe_document
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import InputError, cli, load, parser
from ahmpc.runtime.files import atomic_file, in_scratch, write_json
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import Partial
from ahmpc.runtime.signals import pin_threads
from ahmpc.runtime.timing import Timer
from ahmpc.stages.ablations import variant_config, variant_key, variants
from ahmpc.stages.inputs import read_episode_set
from ahmpc.stages.train_horizon_policy import frozen_of, learner_inputs, train_run


def folder_name(key: str) -> str:
    """A variant's key as a folder name (letters, digits and ``=._-`` only)."""
    return re.sub(r"[^A-Za-z0-9=._-]+", "_", key).strip("_")


def training_config(cfg: Config, vcfg: Config) -> Config:
    """The configuration a variant ``vcfg`` of ``cfg`` trains with: ``vcfg`` with ``cfg``'s
    ``learner.checkpoint`` (the rule only picks which checkpoint is kept)."""
    return replaced_at(vcfg, "learner.checkpoint", cfg.learner.checkpoint)


def plan(cfg: Config, systems) -> tuple[dict[tuple[str, str, int], tuple], list[tuple]]:
    """The stage's jobs, ``(key, system, seed) -> (training config, system, seed)``: one per
    distinct training configuration, system and seed; and its rows, ``(ablation, variant, job,
    rule)`` per option, variant and (system, seed), ``rule`` the variant's ``learner.checkpoint``
    (a training configuration shared by several variants is one job with several rows)."""
    jobs: dict[tuple[str, str, int], tuple] = {}
    rows: list[tuple[str, str, tuple[str, str, int], str]] = []
    for ablation, variant in variants(cfg, LEARNER_ABLATIONS):
        vcfg = variant_config(cfg, ablation, variant)
        tcfg = training_config(cfg, vcfg)
        key = "default" if tcfg == cfg else folder_name(variant_key(cfg, ablation, variant))
        for system in systems:
            for seed in cfg.ablations.learner_seeds:
                jobs.setdefault((key, system, seed), (tcfg, system, seed))
                rows.append((ablation, str(variant), (key, system, seed), vcfg.learner.checkpoint))
    return jobs, rows


def job_name(job: tuple[str, str, int]) -> str:
    """The folder of a run ``(configuration key, system, seed)`` in ``learner_runs``."""
    key, system, seed = job
    return f"{system}/{key}/seed{seed}"


def episode_table(checkpoint_rows: dict[tuple[str, str, int], pd.DataFrame], rows: list[tuple],
                  system: str) -> pd.DataFrame:
    """The stage's episode table of ``system``: per row of :func:`plan`, its job's validation rows
    as the row's rule keeps them, cross-fitted (:func:`ahmpc.train.screened_episodes`;
    ``checkpoint_rows``: job -> the rows of every checkpoint of its run)."""
    from ahmpc.train import screened_episodes

    eps = pd.concat([screened_episodes(checkpoint_rows[job], rule)
                     .assign(ablation=ablation, variant=variant, replicate=job[2], N_fixed=-1)
                     for ablation, variant, job, rule in rows if job[1] == system], ignore_index=True)
    first = ["ablation", "variant", "replicate", "N_fixed"]
    return eps[first + [c for c in eps.columns if c not in first]]


def _screen(folder: Path, *args) -> None:
    from ahmpc.train import CHECKPOINT_ROWS

    summary = train_run(folder / "run", *args, progress=False)
    for name in (CHECKPOINT_ROWS, "validation_curve.csv"):
        (folder / "run" / name).rename(folder / name)
    shutil.rmtree(folder / "run")  # the models: the screen keeps scores only
    write_json(folder / "summary.json", summary)
    _, system, seed = args[:3]
    print(f"[learner_ablations] {system} seed {seed}: kept step {summary['chosen_step']}, validation mean "
          f"{summary['chosen_validation_total']:.3f} (step 0: {summary['step0_validation_total']:.3f}, "
          f"{summary['wall_s']:.0f} s)", flush=True)


def _job(*args) -> tuple[None, dict[str, bytes]]:
    pin_threads()
    return in_scratch(_screen, *args)


def main(argv: list[str] | None = None) -> None:
    from ahmpc.train import CHECKPOINT_ROWS, SCREEN_FOLDS

    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    name = cfg.ablations.episode_set
    sets = {s: {"validation": read_episode_set(cfg, args.root, s, name)} for s in args.systems}  # no training curve
    if len(next(iter(sets.values()))["validation"]) < SCREEN_FOLDS:
        raise InputError(f"{name}.episodes: the screen's cross-fit needs at least {SCREEN_FOLDS} episodes")
    jobs, rows = plan(cfg, args.systems)
    inputs, files = {}, []  # (key, system) -> N* and the frozen value functions of that variant (each read once)
    for (key, system, _), (vcfg, _, _) in jobs.items():
        if (key, system) not in inputs:
            N_star, frozen_vfs, read = learner_inputs(vcfg, args.root, system)
            inputs[key, system] = N_star, frozen_vfs
            files += [f for f in read if f not in files]
    stamp = fingerprint(cfg, [records.episode_set(s, name) for s in args.systems] + files, LEARNER_ABLATIONS)
    partial = Partial(records.learner_runs(), stamp)
    todo = [job for job in jobs if not partial.done(job_name(job))]
    if len(todo) < len(jobs):
        print(f"[{LEARNER_ABLATIONS}] resuming: {len(jobs) - len(todo)} of {len(jobs)} runs kept in {partial.path}")
    # the shortest runs first (a stop loses only the runs under way, the screen spans sessions),
    # collision avoidance (the longer system) first among equals
    todo.sort(key=lambda job: (jobs[job][0].sac.total_steps, job[1] != "collision_avoidance"))
    arguments = []
    for job in todo:
        vcfg, system, seed = jobs[job]
        N_star, frozen_vfs = inputs[job[0], system]
        arguments.append((vcfg, system, seed, sets[system], N_star, frozen_of(frozen_vfs, seed)))

    def store(i: int, result: tuple[None, dict[str, bytes]]) -> None:
        partial.finish(job_name(todo[i]), result[1])

    with Timer(args.root, LEARNER_ABLATIONS):
        run_pool(_job, arguments, cfg.sac.workers, LEARNER_ABLATIONS, cfg.workers.backend, on_done=store)
        checkpoint_rows = {job: pd.read_csv(partial.job(job_name(job)) / CHECKPOINT_ROWS) for job in jobs}
        partial.publish()
        for system in args.systems:
            eps = episode_table(checkpoint_rows, rows, system)
            with atomic_file(records.learner_ablation_episodes(system)) as tmp:
                eps.to_csv(tmp, index=False)
            print(system)
            print(eps.groupby(["ablation", "variant"], sort=False)[["total", "mean_N"]].mean().to_string())
            _, comparisons, chosen = learner_recipe(eps, cfg)
            write_json(records.learner_recipe(system),
                       recipe_document(cfg, system, comparisons, chosen, cfg.ablations.learner_seeds))
            print(f"recipe: {chosen}")


if __name__ == "__main__":
    cli(main)
