"""Stage ``train_horizon_policy``: SAC horizon policies with joint value functions, every seed.

Writes ``data/rl/<system>/seed<s>/{model.safetensors, value_function.json, curve.csv, provenance.json}``
and ``reports/rl/<system>_curve.csv`` (test-set cost every ``sac.eval_every`` steps,
all seeds); the actor's weights (:func:`ahmpc.agents.sac.save_actor`) and the value function of
every seed again under ``models/<system>/rl/seed<s>/`` (kept in git: what the evaluations read). All (system, seed) runs share one pool of ``sac.workers`` processes (or Ray
tasks, ``workers.backend``), one thread each, longest runs first: dvc runs stages one at a
time, so a per-system stage would leave a core idle while its third seed trains. Each
finished run is kept in ``data/rl/<system>.partial/`` and not retrained by a rerun with the
same config, test set and code.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pandas as pd

from ahmpc.config import Config
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.files import atomic_file, in_scratch, replace_dir_with_files, write_json
from ahmpc.runtime.pool import run_pool
from ahmpc.runtime.provenance import fingerprint, write_provenance
from ahmpc.runtime.resume import Partial
from ahmpc.runtime.signals import pin_threads
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import read_episode_set


def _train(folder: Path, cfg: Config, system: str, seed: int, episodes: list) -> dict:
    from ahmpc.train import train_horizon_policy  # torch is imported in the worker only

    summary = train_horizon_policy(cfg, system, seed, episodes, folder)
    write_provenance(folder, cfg, {"summary": summary})
    print(f"[train {system}] seed {seed}: {summary}", flush=True)
    return summary


def _job(*args) -> tuple[dict, dict[str, bytes]]:
    pin_threads()
    return in_scratch(_train, *args)


def _publish_artifacts(records: Records, system: str, seeds) -> None:
    """Every seed's actor and value function under ``models/<system>/rl`` (replaced whole)."""
    from ahmpc.agents.sac import save_actor

    files = {}
    with tempfile.TemporaryDirectory() as tmp:
        for s in seeds:
            actor = save_actor(records.rl_model(system, s), Path(tmp) / f"seed{s}.safetensors")
            files[f"seed{s}/actor.safetensors"] = actor.read_bytes()
            files[f"seed{s}/value_function.json"] = (records.rl_seed_dir(system, s) / "value_function.json").read_bytes()
    replace_dir_with_files(records.model_rl_dir(system), [files])


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__, systems="many").parse_args(argv)
    cfg = load(args)
    records = Records(args.root)
    jobs, partials = [], {}
    for system in args.systems:
        episodes = read_episode_set(cfg, args.root, system, "test")  # the training curve
        stamp = fingerprint(cfg, [records.test_set(system)], "train_horizon_policy")
        partials[system] = Partial(records.rl_dir(system), stamp)
        kept = [s for s in cfg.sac.seeds if partials[system].done(f"seed{s}")]
        if kept:
            print(f"[train {system}] resuming: seeds {kept} kept in {partials[system].path}")
        jobs += [(cfg, system, s, episodes) for s in cfg.sac.seeds if s not in kept]
    jobs.sort(key=lambda job: job[1] != "collision_avoidance")  # collision avoidance first: its runs take longest

    def store(i: int, result: tuple[dict, dict[str, bytes]]) -> None:
        _, system, seed, _ = jobs[i]
        partials[system].finish(f"seed{seed}", result[1])

    with Timer(args.root, "train_horizon_policy"):
        run_pool(_job, jobs, cfg.sac.workers, "train", cfg.workers.backend, on_done=store)
        for system, partial in partials.items():
            summaries = [json.loads((partial.job(f"seed{s}") / "provenance.json").read_text())["summary"]
                         for s in cfg.sac.seeds]
            partial.publish()  # nothing half-written left behind
            _publish_artifacts(records, system, cfg.sac.seeds)
            out = records.rl_dir(system)
            curves = pd.concat([pd.read_csv(out / f"seed{s}" / "curve.csv") for s in cfg.sac.seeds], ignore_index=True)
            with atomic_file(records.training_curve(system)) as tmp:
                curves.to_csv(tmp, index=False)
            write_json(records.training_summary(system), summaries)


if __name__ == "__main__":
    cli(main)
