"""Stage ``evaluate_baselines``: the related-work horizon policies on every episode set.

* *iterative deepening* (Krener 2018; :class:`ahmpc.agents.baselines.IterativeDeepening`) on the
  grid ``baselines.iterative_deepening.horizons`` with decrease factor ``alpha``. Which value
  function it tests the decrease on is a design choice, made on the **validation** set: every
  candidate ``vf_horizons`` (the value functions collected at that fixed horizon, one run per
  collection replicate) is scored there, and the cheapest mean total (ties: the shorter
  horizon) is the one evaluated on the test and evaluation sets; the choice and every
  candidate's validation mean go to ``reports/baselines/<system>_choice.json``. Every horizon it
  tries is charged (:func:`ahmpc.rollout.runner.charge_every_solve`).
* the *supervised* predictors (Gardezi and Hasan 2018) saved by ``train_supervised_predictor``:
  replicate ``r``'s predictor with replicate ``r``'s value function of its reference horizon.

Rows like every evaluation's (kind ``baselines``; ``vf_N`` names the value function's horizon):
``reports/eval/<system>_baselines_steps.parquet`` (one row per step of the sets the analysis reads, :func:`ahmpc.rollout.records.step_sets`; every set's in ``data/``), ``reports/eval/<system>_baselines_episodes.csv``,
recordings of the test-set episodes under ``data/recordings/<system>/baselines``. Resumable per
job (:class:`ahmpc.runtime.resume.KeptJobs`).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from ahmpc.config import EPISODE_SETS, Config
from ahmpc.rollout.records import ITERATIVE_DEEPENING, SUPERVISED, baseline_labels
from ahmpc.runtime.cli import InputError, cli, start
from ahmpc.runtime.files import write_json
from ahmpc.runtime.pool import scratch_job
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import KeptJobs
from ahmpc.runtime.timing import Timer
from ahmpc.stages.inputs import read_episode_sets, read_value_functions


def _policy(cfg: Config, policy: str, replicate: int, inputs: Path):
    """The baseline ``policy`` of ``replicate`` (a factory of the env for iterative deepening, which
    is bound to it)."""
    from ahmpc.agents.baselines import IterativeDeepening, SupervisedHorizon, load_predictors

    if policy == SUPERVISED:
        return SupervisedHorizon(load_predictors(inputs / "supervised.safetensors")[replicate])
    idc = cfg.baselines.iterative_deepening
    return lambda env: IterativeDeepening(env, idc.horizons, idc.alpha)


def _evaluate(folder: Path, cfg: Config, system: str, policy: str, vf_N: int, replicate: int, episode_set: str,
              episodes: list, record: bool, inputs: Path):
    from ahmpc.rollout.jobs import evaluate_job

    return evaluate_job(cfg, system, _policy(cfg, policy, replicate, inputs), str(inputs / "value_function.json"), True,
                        episodes, baseline_labels(policy, vf_N, replicate, episode_set),
                        str(folder) if record else None,
                        progress=f"{system} {episode_set} {policy} (VF of N={vf_N}, replicate {replicate})")


_job = partial(scratch_job, _evaluate)  # one pool job: _evaluate in scratch folders


def choose_vf_horizon(validation) -> tuple[int, dict[int, float]]:
    """The candidate value function's horizon with the cheapest mean validation total (over
    replicates and episodes; ties: the shorter), and every candidate's mean."""
    means = validation.groupby("vf_N").total.mean().sort_index()
    return int(means.idxmin()), {int(n): float(m) for n, m in means.items()}


def input_files(cfg: Config, records, system: str) -> tuple[dict, list[Path]]:
    """The files the jobs of ``system`` read (checked): ``(N, replicate)`` -> the value function of
    every candidate horizon and of the predictor's reference horizon, ``SUPERVISED`` -> the
    predictor; and their paths."""
    from ahmpc.agents.baselines import load_predictors

    idc, sup = cfg.baselines.iterative_deepening, cfg.baselines.supervised
    files, inputs = read_value_functions(cfg, records, system, sorted({*idc.vf_horizons, sup.horizons[-1]}))
    model = records.model_supervised(system)
    if not model.is_file():
        raise InputError(f"{model}: supervised horizon predictor not found; run `dvc repro train_supervised_predictor`")
    found = len(load_predictors(model))
    if found != cfg.collect.replicates:
        raise InputError(f"{model}: holds {found} replicates' predictors, collect.replicates is "
                         f"{cfg.collect.replicates}; run `dvc repro train_supervised_predictor`")
    files[SUPERVISED] = {"supervised.safetensors": model.read_bytes()}
    inputs.append(model)
    return files, inputs


def evaluation_jobs(cfg: Config, system: str, files: dict, sets: dict[str, list], policy: str, vf_N: int,
                    names: tuple[str, ...]) -> list[tuple[str, tuple]]:
    """The ``(name, job)`` pairs of ``policy`` with the value functions of ``vf_N`` on the sets
    ``names`` of ``sets`` (name -> episodes), one per replicate; ``files`` from :func:`input_files`."""
    extra = files[SUPERVISED] if policy == SUPERVISED else {}
    return [(f"{name}/{policy.replace(' ', '_')}/N{vf_N}/r{r}",
             (cfg, system, policy, vf_N, r, name, sets[name], cfg.recordings.rerun and name == "test",
              {**files[vf_N, r], **extra}))
            for name in names for r in range(cfg.collect.replicates)]


def main(argv: list[str] | None = None) -> None:
    args, cfg, records = start(__doc__, "many", argv)
    idc, sup = cfg.baselines.iterative_deepening, cfg.baselines.supervised
    sets, files, inputs = {}, {}, []
    for system in args.systems:
        sets[system], set_files = read_episode_sets(cfg, args.root, system)
        files[system], model_files = input_files(cfg, records, system)
        inputs += set_files + model_files

    def jobs(system: str, policy: str, vf_N: int, names: tuple[str, ...]) -> list[tuple[str, tuple]]:
        return evaluation_jobs(cfg, system, files[system], sets[system], policy, vf_N, names)

    rest = tuple(n for n in EPISODE_SETS if n != "validation")
    with Timer(args.root, "evaluate_baselines"):
        kept = KeptJobs(records, "baselines", args.systems, fingerprint(cfg, inputs, "evaluate_baselines"))
        # the validation set first: every candidate value function of iterative deepening
        first = {s: [job for N in idc.vf_horizons for job in jobs(s, ITERATIVE_DEEPENING, N, ("validation",))]
                 + jobs(s, SUPERVISED, sup.horizons[-1], ("validation",)) for s in args.systems}
        validation = kept.run(first, _job, cfg.collect.workers, "evaluate baselines (validation)", cfg.workers.backend)
        chosen = {}
        for system in args.systems:
            d = validation[system]
            chosen[system], means = choose_vf_horizon(d[d.policy == ITERATIVE_DEEPENING])
            write_json(records.baseline_choice(system), {
                "iterative_deepening_vf_horizon": chosen[system], "validation_mean_total": means,
                "chosen_on": "validation", "alpha": idc.alpha, "horizons": list(idc.horizons)})
            print(f"[evaluate_baselines] {system}: iterative deepening with the value functions of N={chosen[system]} "
                  f"(validation means {means})")
        second = {s: jobs(s, ITERATIVE_DEEPENING, chosen[s], rest) + jobs(s, SUPERVISED, sup.horizons[-1], rest)
                  for s in args.systems}
        kept.run(second, _job, cfg.collect.workers, "evaluate baselines", cfg.workers.backend)
        for system, eps in kept.write().items():
            print(system)
            print(eps.groupby(["set", "policy", "vf_N"])[["total", "computation", "mean_N"]].mean().to_string())


if __name__ == "__main__":
    cli(main)
