"""Stage ``ablations``: the design choices of the unicycle MPC, scored on stored episodes.

Every option of ``ablations`` in ``params.yaml`` (:data:`ahmpc.config.ABLATIONS`) is
varied alone from the defaults of ``params.yaml``, at every fixed horizon of
``ablations.horizons``, on the episode set ``ablations.episode_set`` (the validation episodes:
design choices are made there, never on the test or evaluation episodes):

* ``solver`` and ``starts``: the NLP solver (``ablations.solvers``) and the number of initial
  guesses per solve (``ablations.starts``, ``mpc.collision_avoidance.starts``: the warm start,
  then the detours, after a stall) without a value function, so only the NLP's solution
  differs: episode cost and solve time (every start counted);
* the value-function design, each variant's value function learned from ``ablations.steps``
  closed-loop steps exactly as in :func:`ahmpc.collect.collect_fixed_horizon`, then the MPC is
  scored with it: ``vf_features`` and ``vf_anchor`` (``collision_avoidance.<option>``), ``structure``,
  ``fit_mode``, ``polyak``, ``violation`` and ``lower_bound`` (``value_function.<option>``). Each is learned
  ``ablations.replicates`` times, replicate ``r`` from the collection seed of
  :func:`ahmpc.collect.replicate_config` (as the stage ``collect_fixed_horizon`` seeds its
  replicates), so the comparisons see how much a choice's effect depends on the collection's
  random draws (at N = 5 one seed reaches 16 of 20 goals and the next 0: docs/design_choices.md).

A variant equal to the default is the same configuration for every option, so it is learned and
scored once per replicate (:func:`variant_key`) and its rows appear under each option. The solver
and starts comparisons have no value function: one deterministic run, ``replicate`` -1 (as in
the records); their defaults are one configuration (``default-novf``), scored once.

Writes ``reports/ablations/collision_avoidance_episodes.csv`` (one row per option, variant,
replicate and episode: columns ``ablation`` (the option), ``variant``, ``replicate`` plus the
usual episode record) and the value functions under
``data/ablations/collision_avoidance/<key>/r<r>/N<N>/value_function.json`` (``<key>`` is
``default`` or ``<option>=<variant>``; the folder is built aside and swapped in whole once every
job has finished; the episode set is checked first).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ahmpc.agents import FixedHorizon
from ahmpc.collect import collect_fixed_horizon, replicate_config
from ahmpc.config import Config, ablation_named, ablations_of, replaced_at, to_dict, value_at
from ahmpc.rollout.jobs import evaluate_job
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.files import atomic_file, in_scratch, replace_dir_with_files
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.signals import pin_threads
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import read_episode_set

SYSTEM = "collision_avoidance"


def variant_config(cfg: Config, label: str, variant: str | float) -> Config:
    """``cfg`` with one design choice of the unicycle MPC (an ablation label) set to ``variant``
    (a number given as text, e.g. ``"3"`` starts, is read as the number its key holds)."""
    path = ablation_named(label).path
    default = value_at(cfg, path)
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        variant = type(default)(variant)
    return replaced_at(cfg, path, variant)


def uses_value_function(label: str) -> bool:
    """The MPC options (solver, starts) are compared without a value function, every other option with one."""
    return ablation_named(label).uses_value_function


def variant_key(cfg: Config, ablation: str, variant: str | float) -> str:
    """Folder name of a variant's configuration: ``default`` when it equals ``cfg``'s."""
    vcfg = variant_config(cfg, ablation, variant)
    same = (to_dict(vcfg) == to_dict(cfg))
    return f"{'default' if same else f'{ablation}={variant}'}{'' if uses_value_function(ablation) else '-novf'}"


def variants(cfg: Config, stage: str = "ablations") -> list[tuple[str, str | float]]:
    """Every (ablation, variant) of ``cfg.ablations`` that ``stage`` scores (this one: the MPC's
    design; ``learner_ablations``: the learner's options), in the order of the report's table."""
    return [(a.label, v) for a in ablations_of(stage) for v in getattr(cfg.ablations, a.option)]


def replicates_of(cfg: Config, ablation: str) -> list[int]:
    """The replicates an option is learned in: ``0 .. ablations.replicates - 1``; ``[-1]``
    (one deterministic run) for the MPC options, compared without a value function."""
    return list(range(cfg.ablations.replicates)) if uses_value_function(ablation) else [-1]


def _ablate(folder: Path, cfg: Config, ablation: str, variant: str | float, key: str, N: int, replicate: int,
            episodes: list) -> pd.DataFrame:
    vcfg = variant_config(cfg, ablation, variant)
    vf_path = None
    if uses_value_function(ablation):
        result = collect_fixed_horizon(replicate_config(vcfg, replicate), SYSTEM, N, steps=cfg.ablations.steps,
                                       progress=False)
        vf_path = folder / key / f"r{replicate}" / f"N{N}" / "value_function.json"
        result.value_function.save(vf_path)
    labels = {"policy": f"N={N}", "kind": "fixed", "N_fixed": N, "seed": -1, "replicate": replicate}
    _, eps = evaluate_job(vcfg, SYSTEM, FixedHorizon(N), str(vf_path) if vf_path else None, vf_path is not None,
                          episodes, labels, None)
    print(f"[ablations] {key} replicate {replicate} N={N}: mean total {eps.total.mean():.2f}, "
          f"mean solve {eps.mean_solve_time_ms.mean():.2f} ms", flush=True)
    return eps


def plan(cfg: Config, episodes: list) -> tuple[dict[tuple[str, int, int], tuple], list[tuple]]:
    """The stage's jobs, ``(key, N, replicate) -> arguments of _ablate``: one per distinct
    configuration, horizon and replicate; and its rows, ``(ablation, variant, job)`` per option
    and variant (a configuration shared by several options is one job with several rows)."""
    jobs: dict[tuple[str, int, int], tuple] = {}
    rows: list[tuple[str, str | float, tuple[str, int, int]]] = []
    for ablation, variant in variants(cfg):
        key = variant_key(cfg, ablation, variant)
        for r in replicates_of(cfg, ablation):
            for N in cfg.ablations.horizons:
                jobs.setdefault((key, N, r), (cfg, ablation, variant, key, N, r, episodes))
                rows.append((ablation, variant, (key, N, r)))
    return jobs, rows


def _job(*args) -> tuple[pd.DataFrame, dict[str, bytes]]:
    pin_threads()
    return in_scratch(_ablate, *args)


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__).parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    episodes = read_episode_set(cfg, args.root, SYSTEM, cfg.ablations.episode_set)
    jobs, rows = plan(cfg, episodes)
    with Timer(args.root, "ablations"):
        results = dict(zip(jobs, run_pool(_job, list(jobs.values()), cfg.collect.workers, "ablations",
                                          cfg.workers.backend)))
        eps = pd.concat([results[job][0].assign(ablation=ablation, variant=str(variant))
                         for ablation, variant, job in rows], ignore_index=True)
        eps = eps[["ablation", "variant"] + [c for c in eps.columns if c not in ("ablation", "variant")]]
        with atomic_file(records.ablation_episodes(SYSTEM)) as tmp:
            eps.to_csv(tmp, index=False)
        replace_dir_with_files(records.ablation_dir(SYSTEM), [files for _, files in results.values()])
        print(eps.groupby(["ablation", "variant", "N_fixed"], sort=False)[["total", "mean_solve_time_ms"]].mean().to_string())


if __name__ == "__main__":
    cli(main)
