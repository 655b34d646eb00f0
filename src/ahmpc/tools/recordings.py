"""The test-set episodes again, from the committed models: ``make recordings``.

``python -m ahmpc.tools.recordings [--root .] [--params params.yaml]`` reruns the test episodes of
every policy the study evaluates -- every fixed horizon with the value function of each
collection replicate and without one, every SAC seed with and without its value function,
iterative deepening with the value functions chosen on validation
(``reports/baselines/<system>_choice.json``), the supervised predictor and the best (horizon,
value function) pair (``reports/headroom/<system>_choice.json``) -- with the study's
own evaluation jobs, from what is in git: ``data/episode_sets``, the value functions, actors
and predictor under ``models/`` and ``params.yaml``. Nothing is trained and nothing under
``reports/`` is written (the step tables the notebooks read are in git,
``reports/eval/<system>_<kind>_steps.parquet``). It writes the rerun recordings of the test
episodes, ``data/recordings/<system>/<kind>/*.rrd`` (replaced whole).

Every episode is deterministic, so the recomputed episode rows are checked against the test-set
rows of the committed ``reports/eval/<system>_<kind>_episodes.csv`` (every column but wall
times): the tool prints, per table, that they are identical or what differs (floating-point
results can differ between CPU models). ``--strict`` makes a difference an error.

Finished jobs are kept in ``data/.recordings.partial`` and not rerun after an interruption; a
missing input is one line naming the file.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd

from ahmpc.config import SYSTEMS, Config
from ahmpc.errors import UserError
from ahmpc.rollout.records import BEST_VF_PAIR, ITERATIVE_DEEPENING, SUPERVISED, Records
from ahmpc.runtime.cli import InputError, cli, load, parser
from ahmpc.runtime.files import replace_dir
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import run_evaluation
from ahmpc.stages.inputs import read_episode_set, read_value_functions

SCRATCH = "data/.recordings.partial"  # under the root: the tool's own records while it runs
KINDS = ("fixed", "rl", "baselines", "headroom")


def _groups(cfg: Config, records: Records, root: Path, kind: str) -> tuple[dict, list[Path]]:
    """Every system's test-set jobs of ``kind``, as the evaluate stage builds them, and their input files."""
    from ahmpc.stages import evaluate_baselines, evaluate_fixed_horizons, evaluate_headroom, evaluate_horizon_policy

    groups, inputs = {}, []
    for system in SYSTEMS:
        sets = {"test": read_episode_set(cfg, root, system, "test")}
        inputs.append(records.test_set(system))
        if kind == "fixed":
            groups[system], files = evaluate_fixed_horizons.evaluation_jobs(cfg, records, system, sets)
        elif kind == "rl":
            groups[system], files = evaluate_horizon_policy.evaluation_jobs(cfg, records, system, sets)
        elif kind == "headroom":
            N, vf_N = _chosen(records.headroom_choice(system), "best_vf_pair", "evaluate_headroom", ("N", "vf_N"))
            found, files = read_value_functions(cfg, records, system, [vf_N])
            groups[system] = evaluate_headroom.evaluation_jobs(cfg, system, found, sets, BEST_VF_PAIR, N, vf_N, "test")
            inputs.append(records.headroom_choice(system))
        else:
            found, files = evaluate_baselines.input_files(cfg, records, system)
            chosen = _chosen(records.baseline_choice(system), "iterative_deepening_vf_horizon", "evaluate_baselines")
            sup = cfg.baselines.supervised.horizons[-1]
            groups[system] = [*evaluate_baselines.evaluation_jobs(cfg, system, found, sets, ITERATIVE_DEEPENING,
                                                                  chosen, ("test",)),
                              *evaluate_baselines.evaluation_jobs(cfg, system, found, sets, SUPERVISED, sup, ("test",))]
            inputs.append(records.baseline_choice(system))
        inputs += files
    return groups, inputs


def _chosen(path: Path, key: str, stage: str, fields: tuple[str, ...] = ()):
    """``key`` of the choice file ``path`` as an int, or the ints of its ``fields``."""
    try:
        value = json.loads(path.read_text())[key]
        return tuple(int(value[f]) for f in fields) if fields else int(value)
    except FileNotFoundError:
        raise InputError(f"{path}: not found (written by `dvc repro {stage}`)") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: no {key!r} ({type(exc).__name__}: {exc})") from None


def test_set_rows(path: Path) -> pd.DataFrame:
    """The test-set rows of an episode or step table, in their order, index reset."""
    frame = pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)
    return frame[frame["set"] == "test"].reset_index(drop=True)


def check_against_committed(records: Records, scratch: Records, system: str, kind: str) -> str | None:
    """``None`` if the rerun episode rows equal the committed test-set rows, else what differs."""
    from ahmpc.tools.compare import compare_frames

    committed = records.episodes(system, kind)
    if not committed.is_file():
        return f"{committed} is not there to compare with"
    rerun, rows = pd.read_csv(scratch.episodes(system, kind)), test_set_rows(committed)
    # a column other sets' rows fill (the rollout's simulated_steps) is empty in the test rows
    empty = [c for c in rows.columns if c not in rerun.columns and rows[c].isna().all()]
    return compare_frames(rows.drop(columns=empty), rerun)


def main(argv: list[str] | None = None) -> None:
    p = parser(__doc__.split("\n\n")[0])
    p.add_argument("--strict", action="store_true", help="a difference from the committed episode rows is an error")
    args = p.parse_args(argv)
    args.root = Path(args.root)
    cfg = load(args)
    if not cfg.recordings.rerun:
        raise UserError(f"{args.params}: recordings.rerun is false; set it to true to record the test episodes")
    records, scratch = Records(args.root), Records(args.root / SCRATCH)
    plans = {kind: _groups(cfg, records, args.root, kind) for kind in KINDS}  # every input checked first
    workers = {"fixed": cfg.collect.workers, "rl": cfg.sac.workers, "baselines": cfg.collect.workers,
               "headroom": cfg.collect.workers}
    for kind, (groups, inputs) in plans.items():
        stamp = fingerprint(cfg, inputs, f"recordings_{kind}")
        run_evaluation(scratch, kind, groups, _job(kind), workers[kind], f"recordings {kind}", cfg.workers.backend, stamp)
    differ = []
    for kind in KINDS:
        for system in SYSTEMS:
            diff = check_against_committed(records, scratch, system, kind)
            rows = len(pd.read_csv(scratch.episodes(system, kind)))
            print(f"[recordings] {system} {kind}: {rows} test episodes, "
                  + (f"DIFFER from {records.episodes(system, kind)}: {diff}" if diff else
                     f"identical to the test rows of {records.episodes(system, kind)}"))
            differ += [f"{system} {kind}"] if diff else []
            replace_dir(scratch.recordings(system, kind), records.recordings(system, kind))
    shutil.rmtree(args.root / SCRATCH)
    print(f"[recordings] recordings under {records.data / 'recordings'}; view one with `rerun <file>.rrd`")
    if differ and args.strict:
        raise UserError(f"{records.reports / 'eval'}: the rerun test episodes differ from the committed ones "
                        f"({', '.join(differ)})")


def _job(kind: str):
    from ahmpc.stages import evaluate_baselines, evaluate_fixed_horizons, evaluate_headroom, evaluate_horizon_policy

    return {"fixed": evaluate_fixed_horizons, "rl": evaluate_horizon_policy, "baselines": evaluate_baselines,
            "headroom": evaluate_headroom}[kind]._job


if __name__ == "__main__":
    cli(main)
