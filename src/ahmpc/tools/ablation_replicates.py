"""The stage ``ablations`` with more collection replicates: ``python -m ahmpc.tools.ablation_replicates``.

    python -m ahmpc.tools.ablation_replicates [--root .] [--replicates 3] [--out docs/evidence/ablation_replicates]

The stage ``ablations`` learns one value function per (variant, horizon), from the collection
root seed ``collect.seed``, and its paired comparisons resample the (horizon, episode) pairs:
their intervals do not contain how much a design choice's effect depends on the random draws of
the collection, which the in-loop collection amplifies (issue 10: 14x between machines). This
tool adds replicates ``1 .. R-1`` to every value-function variant of the stage's table: the same
jobs as the stage (:func:`ahmpc.stages.ablations._job`) from the collection seed of each
replicate (``replicate_config``, as ``collect_fixed_horizon`` seeds its replicates), scored on
the same episodes; the stage's own rows are replicate 0 (same seeds, same code: the same
numbers). The solver comparison has no value function, so it is deterministic and not repeated.

Writes, in ``--out``: ``episodes.csv`` (the stage's rows plus the new ones, column
``replicate``), ``comparisons.csv`` (every variant against its default, bootstrapped over the
pairs and the replicates: :func:`ahmpc.evaluation.intervals.ablation_comparisons`) and
``design_choices.md`` (the report's "Design choices" section on these rows, with the decision
of the selection rule). Not a DVC stage: evidence for ``docs/vf_design_notes.md``. Finished jobs
are kept in ``<out>/jobs.partial`` and not recomputed when the run is resumed with the same
params, stage table and code. Jobs run on ``collect.workers`` processes, ``workers.backend``.
"""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd

from ahmpc.config import Config
from ahmpc.errors import UserError
from ahmpc.evaluation.intervals import ablation_comparisons
from ahmpc.evaluation.markdown import design_choices
from ahmpc.evaluation.records import Records, load_ablations
from ahmpc.evaluation.statistics import ablation_defaults
from ahmpc.stages import ablations as stage
from ahmpc.stages.collect_fixed_horizon import replicate_config
from ahmpc.stages.common import Partial, atomic_file, cli, fingerprint, load, parser, run_pool
from ahmpc.stages.inputs import read_episode_set

DEFAULT_OUT = "docs/evidence/ablation_replicates"


def check_stage_rows(cfg: Config, rows: pd.DataFrame, path: Path) -> None:
    """The stage's table must be that of ``cfg`` (same variants and horizons), else one line."""
    have = set(zip(rows.ablation, rows.variant.astype(str), rows.N_fixed))
    want = {(ablation, str(variant), N) for ablation, variant in stage.variants(cfg) for N in cfg.ablations.horizons}
    if have != want:
        missing, extra = sorted(want - have)[:3], sorted(have - want)[:3]
        raise UserError(f"{path}: its (ablation, variant, horizon) rows are not those of `ablations` in the params "
                        f"(missing {missing}, not in the params {extra}); rerun `dvc repro ablations`")
    if "replicate" in rows.columns:
        raise UserError(f"{path} already has a `replicate` column: give the stage's own table")


def jobs_of(cfg: Config, replicates: int, episodes: list) -> dict[str, tuple]:
    """Partial-job name -> arguments of :func:`ahmpc.stages.ablations._job`, one per distinct
    value-function configuration, horizon and replicate ``1 .. replicates-1``."""
    jobs: dict[str, tuple] = {}
    for r in range(1, replicates):
        rcfg = replicate_config(cfg, r)
        for ablation, variant in stage.variants(cfg):
            if not stage.uses_value_function(ablation):
                continue
            key = stage.variant_key(cfg, ablation, variant)
            for N in cfg.ablations.horizons:
                jobs.setdefault(job_name(key, N, r), (rcfg, ablation, variant, key, N, episodes))
    return jobs


def job_name(key: str, N: int, replicate: int) -> str:
    return f"r{replicate}/{key}/N{N}"


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument("--replicates", type=int, default=3, help="replicates per configuration, the stage's included")
    p.add_argument("--out", default=None, help=f"output folder (default: <root>/{DEFAULT_OUT})")
    args = p.parse_args(argv)
    if args.replicates < 2:
        raise UserError(f"--replicates {args.replicates}: at least 2 (replicate 0 is the stage's own)")
    cfg = load(args)
    root = Path(args.root)
    out = Path(args.out) if args.out else root / DEFAULT_OUT
    stage_csv = Records(root).ablation_episodes(stage.SYSTEM)
    base = load_ablations(root, stage.SYSTEM)
    check_stage_rows(cfg, base, stage_csv)
    episodes = read_episode_set(cfg, root, stage.SYSTEM, cfg.ablations.episode_set)
    jobs = jobs_of(cfg, args.replicates, episodes)
    partial = Partial(out / "jobs", fingerprint(cfg, [stage_csv]))
    todo = [name for name in jobs if not partial.done(name)]
    print(f"[ablation_replicates] {len(jobs)} jobs ({args.replicates - 1} new replicates), {len(jobs) - len(todo)} "
          f"kept in {partial.path}", flush=True)

    def store(i: int, result: tuple) -> None:
        eps, files = result
        buf = io.StringIO()
        eps.to_csv(buf, index=False)
        partial.finish(todo[i], {**files, "episodes.csv": buf.getvalue().encode()})

    run_pool(stage._job, [jobs[name] for name in todo], cfg.collect.workers, "ablation replicates",
             cfg.workers.backend, on_done=store)
    done = {name: pd.read_csv(partial.job(name) / "episodes.csv") for name in jobs}
    new = []
    for r in range(1, args.replicates):
        for ablation, variant in stage.variants(cfg):
            if stage.uses_value_function(ablation):
                for N in cfg.ablations.horizons:
                    eps = done[job_name(stage.variant_key(cfg, ablation, variant), N, r)]
                    new.append(eps.assign(ablation=ablation, variant=str(variant), replicate=r))
    rows = pd.concat([base.assign(replicate=0), *new], ignore_index=True)
    rows = rows[["ablation", "variant", "replicate"] + [c for c in base.columns if c not in ("ablation", "variant")]]
    st = cfg.statistics
    cmp = ablation_comparisons(rows, ablation_defaults(cfg), seed=st.seed, reps=st.reps, confidence=st.confidence)
    with atomic_file(out / "episodes.csv") as tmp:
        rows.to_csv(tmp, index=False)
    with atomic_file(out / "comparisons.csv") as tmp:
        cmp.to_csv(tmp, index=False)
    shown = out.resolve().relative_to(root.resolve()) if out.resolve().is_relative_to(root.resolve()) else out
    source = (f"`python -m ahmpc.tools.ablation_replicates --replicates {args.replicates}` "
              f"(`{shown / 'episodes.csv'}`: the stage's rows as replicate 0)")
    with atomic_file(out / "design_choices.md") as tmp:
        tmp.write_text("\n".join(design_choices(cfg, rows, source=source)) + "\n")
    print(cmp.to_string(index=False))
    print(f"[ablation_replicates] wrote {out}/episodes.csv, comparisons.csv, design_choices.md")


if __name__ == "__main__":
    cli(main)
