"""Stage ``train_horizon_policy``: SAC horizon policies with the options of ``learner``, every seed.

With ``learner.recipe: screened`` the options are ``learner``'s (and ``sac.total_steps``)
overridden by the recipe the stage ``learner_ablations`` chose on the validation set,
``reports/ablations/<system>_learner_recipe.json`` (:func:`ahmpc.stages.recipe.learner_config`); with
``defaults`` those of ``params.yaml``.

Writes ``data/rl/<system>/seed<s>/`` (:func:`ahmpc.train.train_horizon_policy`'s files and
``provenance.json``), ``reports/rl/<system>_curve.csv`` (test-set cost every ``sac.eval_every``
steps, all seeds: for reporting only) and ``reports/rl/<system>_validation_curve.csv`` (the
validation-set cost the checkpoint is chosen on, ``learner.checkpoint``); under
``models/<system>/rl/seed<s>/`` (kept in git: what the evaluations read) the chosen checkpoint's
actor and value function, the step-0 checkpoint in ``step0/`` and ``learner.json`` (``N*``, the
chosen step). ``N*``, the best fixed horizon on the validation set (the results page's rule,
:func:`ahmpc.analysis.intervals.best_fixed_horizon`), is read from the fixed-horizon records
when ``learner`` needs it (a residual action, the frozen value function of its collection). All (system, seed) runs share one pool of ``sac.workers`` processes (or Ray
tasks, ``workers.backend``), one thread each, longest runs first: dvc runs stages one at a
time, so a per-system stage would leave a core idle while its third seed trains. Each
finished run is kept in ``data/rl/<system>.partial/`` and not retrained by a rerun with the
same config, test set and code.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ahmpc.config import Config
from ahmpc.stages.recipe import learner_config
from ahmpc.rollout.records import Records, load_episodes
from ahmpc.runtime.cli import InputError, cli, load, parser
from ahmpc.runtime.files import atomic_file, in_scratch, replace_dir_with_files, write_json
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.provenance import fingerprint, write_provenance
from ahmpc.runtime.resume import Partial
from ahmpc.runtime.signals import pin_threads
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import check_value_function, read_episode_set


def best_fixed(cfg: Config, root: Path, system: str) -> int:
    """``N*``: the fixed horizon (with value function) of the lowest mean validation total."""
    from ahmpc.analysis.intervals import best_fixed_horizon

    try:
        validation = load_episodes(root, system, kinds=("fixed",), episode_set="validation")
    except (FileNotFoundError, ValueError) as exc:
        raise InputError(f"learner needs N* ({exc})") from None
    validation = validation[validation.vf & validation.N_fixed.isin(cfg.collect.horizons)]
    if validation.empty:
        raise InputError(f"learner needs N*: {Records(root).episodes(system, 'fixed')} has no validation rows "
                         f"with value function; run `dvc repro evaluate_fixed_horizons@{system}`")
    return best_fixed_horizon(validation, run="replicate")


def learner_inputs(cfg: Config, root: Path, system: str) -> tuple[int | None, tuple[bytes, ...] | None, list[Path]]:
    """``N*`` (``None`` unless ``learner`` needs it), the frozen value functions' bytes, one per
    collection replicate of ``N*`` (``None`` unless ``learner.value_function: frozen``; seed ``s``
    trains with replicate ``s mod collect.replicates``, :func:`frozen_of`) and the files they were read from."""
    if not cfg.learner.needs_best_fixed:
        return None, None, []
    records = Records(root)
    N_star = best_fixed(cfg, root, system)
    files = [records.episodes(system, "fixed")]
    if cfg.learner.value_function != "frozen":
        return N_star, None, files
    paths = [records.model_fixed_value_function(system, N_star, r) for r in range(cfg.collect.replicates)]
    for path in paths:
        check_value_function(cfg, system, path, f"collect_fixed_horizon@{system}")
    return N_star, tuple(path.read_bytes() for path in paths), files + paths


def frozen_of(frozen_vfs: tuple[bytes, ...] | None, seed: int) -> bytes | None:
    """The frozen value function SAC seed ``seed`` trains with: collection replicate ``seed mod``
    their number (each seed its own collection, as far as there are replicates)."""
    return None if frozen_vfs is None else frozen_vfs[seed % len(frozen_vfs)]


def train_run(folder: Path, cfg: Config, system: str, seed: int, sets: dict, N_star: int | None,
              frozen_vf: bytes | None, progress: bool = True) -> dict:
    """One SAC run (:func:`ahmpc.train.train_horizon_policy`) into ``folder``, the frozen value
    function given as its file's bytes; returns its summary."""
    from ahmpc.train import train_horizon_policy  # torch is imported in the worker only
    from ahmpc.value_function import QuadraticValueFunction

    vf = QuadraticValueFunction.from_dict(json.loads(frozen_vf)) if frozen_vf is not None else None
    return train_horizon_policy(cfg, system, seed, sets, folder, N_star=N_star, frozen_vf=vf, progress=progress)


def _train(folder: Path, cfg: Config, system: str, seed: int, sets: dict, N_star: int | None,
           frozen_vf: bytes | None) -> dict:
    summary = train_run(folder, cfg, system, seed, sets, N_star, frozen_vf)
    write_provenance(folder, cfg, {"summary": summary})
    print(f"[train {system}] seed {seed}: {summary}", flush=True)
    return summary


def _job(*args) -> tuple[dict, dict[str, bytes]]:
    pin_threads()
    return in_scratch(_train, *args)


def _publish_artifacts(records: Records, system: str, seeds, summaries: list[dict]) -> None:
    """Every seed's kept checkpoints and ``learner.json`` under ``models/<system>/rl`` (replaced whole)."""
    files = {}
    for s, summary in zip(seeds, summaries):
        run = records.rl_seed_dir(system, s)
        for checkpoint in ("chosen", "step0"):
            target = records.model_rl_checkpoint(system, s, checkpoint).relative_to(records.model_rl_dir(system))
            for name in ("actor.safetensors", "value_function.json", "normalization.json"):
                if (run / checkpoint / name).is_file():
                    files[f"{target}/{name}"] = (run / checkpoint / name).read_bytes()
        keep = {k: summary[k] for k in ("N_star", "checkpoint", "chosen_step", "chosen_validation_total",
                                        "step0_validation_total", "steps", "learner")}
        files[f"seed{s}/learner.json"] = (json.dumps(keep, indent=1) + "\n").encode()
    replace_dir_with_files(records.model_rl_dir(system), [files])


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    jobs, partials = [], {}
    for system in args.systems:
        # validation: the checkpoint's choice; test: the training curve
        sets = {name: read_episode_set(cfg, args.root, system, name) for name in ("validation", "test")}
        scfg, recipe = learner_config(cfg, args.root, system)
        N_star, frozen_vfs, inputs = learner_inputs(scfg, args.root, system)
        stamp = fingerprint(scfg, [records.episode_set(system, name) for name in sets] + inputs + recipe,
                            "train_horizon_policy")
        partials[system] = Partial(records.rl_dir(system), stamp)
        kept = [s for s in cfg.sac.seeds if partials[system].done(f"seed{s}")]
        if kept:
            print(f"[train {system}] resuming: seeds {kept} kept in {partials[system].path}")
        jobs += [(scfg, system, s, sets, N_star, frozen_of(frozen_vfs, s)) for s in cfg.sac.seeds if s not in kept]
    jobs.sort(key=lambda job: job[1] != "collision_avoidance")  # collision avoidance first: its runs take longest

    def store(i: int, result: tuple[dict, dict[str, bytes]]) -> None:
        _, system, seed = jobs[i][:3]
        partials[system].finish(f"seed{seed}", result[1])

    with Timer(args.root, "train_horizon_policy"):
        run_pool(_job, jobs, cfg.sac.workers, "train", cfg.workers.backend, on_done=store)
        for system, partial in partials.items():
            summaries = [json.loads((partial.job(f"seed{s}") / "provenance.json").read_text())["summary"]
                         for s in cfg.sac.seeds]
            partial.publish()  # nothing half-written left behind
            _publish_artifacts(records, system, cfg.sac.seeds, summaries)
            out = records.rl_dir(system)
            for name, path in (("curve.csv", records.training_curve(system)),
                               ("validation_curve.csv", records.validation_curve(system))):
                curves = pd.concat([pd.read_csv(out / f"seed{s}" / name) for s in cfg.sac.seeds], ignore_index=True)
                with atomic_file(path) as tmp:
                    curves.to_csv(tmp, index=False)
            write_json(records.training_summary(system), summaries)


if __name__ == "__main__":
    cli(main)
