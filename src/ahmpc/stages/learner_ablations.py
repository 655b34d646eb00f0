"""Stage ``learner_ablations``: the learner's options, scored on stored episodes of both systems.

Every learner option of ``ablations`` in ``params.yaml`` (:data:`ahmpc.config.ABLATIONS` of
stage ``learner_ablations``: ``learner.<option>`` and ``sac.total_steps``) is varied alone from
the defaults of ``params.yaml``, as the stage ``ablations`` varies the MPC's design
(:func:`ahmpc.stages.ablations.variants`, :func:`~ahmpc.stages.ablations.variant_config`). Each
variant trains one SAC run per seed of ``ablations.learner_seeds`` exactly as the stage
``train_horizon_policy`` does (:func:`ahmpc.train.train_horizon_policy`, its checkpoint kept by
the variant's ``learner.checkpoint``); the run's score is its kept checkpoint's episode rows on
``ablations.episode_set`` (the validation set, also the set the checkpoint is chosen on: design
choices are made there, never on the test or evaluation episodes). A variant equal to the
default is one configuration for every option, trained once per (system, seed); so is a variant
of ``learner.checkpoint`` alone (the rule only picks which checkpoint is kept, never changes the
training): it is scored from its training configuration's rows of the checkpoint its rule keeps
(:func:`ahmpc.train.rule_episodes_file`).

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
from pathlib import Path

import pandas as pd

from ahmpc.analysis.statistics import learner_recipe
from ahmpc.config import LEARNER_ABLATIONS, Config, replaced_at
from ahmpc.stages.recipe import recipe_document
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.files import atomic_file, in_scratch, write_json
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.signals import pin_threads
from ahmpc.runtime.timing import Timer
from ahmpc.stages.ablations import variant_config, variant_key, variants
from ahmpc.stages.inputs import read_episode_set
from ahmpc.stages.train_horizon_policy import learner_inputs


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


def episode_table(results: dict[tuple[str, str, int], dict[str, pd.DataFrame]], rows: list[tuple],
                  system: str) -> pd.DataFrame:
    """The stage's episode table of ``system``: per row of :func:`plan`, the validation rows of
    its job's checkpoint that the row's rule keeps (``results``: job -> rule -> rows)."""
    eps = pd.concat([results[job][rule].assign(ablation=ablation, variant=variant, replicate=job[2], N_fixed=-1)
                     for ablation, variant, job, rule in rows if job[1] == system], ignore_index=True)
    first = ["ablation", "variant", "replicate", "N_fixed"]
    return eps[first + [c for c in eps.columns if c not in first]]


def _screen(folder: Path, cfg: Config, system: str, seed: int, sets: dict, N_star: int | None,
            frozen_vf: bytes | None) -> dict[str, pd.DataFrame]:
    import json

    from ahmpc.train import CHECKPOINT_RULES, rule_episodes_file, train_horizon_policy
    from ahmpc.value_function import QuadraticValueFunction

    vf = QuadraticValueFunction.from_dict(json.loads(frozen_vf)) if frozen_vf is not None else None
    summary = train_horizon_policy(cfg, system, seed, sets, folder, N_star=N_star, frozen_vf=vf, progress=False)
    eps = {rule: pd.read_csv(folder / rule_episodes_file(rule)) for rule in CHECKPOINT_RULES}
    print(f"[learner_ablations] {system} seed {seed}: kept step {summary['chosen_step']}, validation mean total "
          + ", ".join(f"{eps[rule].total.mean():.3f} ({rule})" for rule in CHECKPOINT_RULES), flush=True)
    return eps


def _job(*args) -> tuple[dict[str, pd.DataFrame], dict[str, bytes]]:
    pin_threads()
    return in_scratch(_screen, *args)


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    name = cfg.ablations.episode_set
    sets = {s: {"validation": read_episode_set(cfg, args.root, s, name),  # the checkpoint's choice and the score
                "test": read_episode_set(cfg, args.root, s, "test")} for s in args.systems}
    jobs, rows = plan(cfg, args.systems)
    inputs = {}  # (key, system) -> N* and the frozen value function of that variant (each read once)
    for (key, system, _), (vcfg, _, _) in jobs.items():
        if (key, system) not in inputs:
            inputs[key, system] = learner_inputs(vcfg, args.root, system)[:2]
    arguments = [(vcfg, system, seed, sets[system], *inputs[key, system])
                 for (key, _, _), (vcfg, system, seed) in jobs.items()]
    with Timer(args.root, LEARNER_ABLATIONS):
        done = run_pool(_job, arguments, cfg.sac.workers, LEARNER_ABLATIONS, cfg.workers.backend)
        results = {job: result[0] for job, result in zip(jobs, done)}
        for system in args.systems:
            eps = episode_table(results, rows, system)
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
