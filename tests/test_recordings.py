"""``make recordings`` (:mod:`ahmpc.tools.recordings`) on a tiny study, and what a fresh clone's
``dvc repro`` says (:func:`ahmpc.runtime.cli.refuse_rerun_on_a_clone`).

The tiny study: stored episode sets, committed-style models under ``models/`` (value functions,
SAC actors, the supervised predictor) and the three evaluate stages run on them. Then
``data/eval`` and ``data/recordings`` are deleted, as in a clone, and the tool must rebuild the
test-set recordings from ``models/`` alone, equal to what the stages wrote, without touching
``reports/`` or ``models/``."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_faults import _Shaped, one_line_error, run_cli, tiny_raw, write_params

from ahmpc.config import SYSTEMS, load_config
from ahmpc.rollout.records import Records, step_sets
from ahmpc.stages import evaluate_baselines, evaluate_fixed_horizons, evaluate_headroom, evaluate_horizon_policy
from ahmpc.stages import make_episode_sets as test_set_stage
from ahmpc.runtime.cli import RERUN_STUDY, cli
from ahmpc.tools import recordings

KINDS = ("fixed", "rl", "baselines", "headroom")


def _md5s(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _write_models(cfg, rec: Records) -> None:
    """Value functions, SAC actors and predictors of the shapes the stages expect (untrained)."""
    from ahmpc.agents.baselines import fit_supervised_predictor, save_predictors
    from ahmpc.agents.sac import horizon_observation_shape, make_sac, save_sac
    from ahmpc.systems import make_model
    from ahmpc.value_function import QuadraticValueFunction

    rng = np.random.default_rng(0)
    for system in SYSTEMS:
        nz = make_model(cfg, system).nz

        def vf(path: Path) -> None:
            B = rng.normal(size=(nz, nz))
            QuadraticValueFunction(P=0.1 * B @ B.T, q=np.zeros(nz), c=0.0).save(path)

        for N in cfg.collect.horizons:
            for r in range(cfg.collect.replicates):
                vf(rec.model_fixed_value_function(system, N, r))
        n_obs = horizon_observation_shape(cfg, system)[0]
        for s in cfg.sac.seeds:
            for checkpoint in ("chosen", "step0"):
                folder = rec.model_rl_checkpoint(system, s, checkpoint)
                save_sac(make_sac(cfg, _Shaped(n_obs), s, system), folder / "actor.safetensors", actor_only=True)
                vf(folder / "value_function.json")
            rec.model_rl_learner(system, s).write_text('{"N_star": null, "checkpoint": "validation"}\n')
        X = rng.normal(size=(40, n_obs))
        frame = pd.DataFrame(X, columns=[f"obs_{j}" for j in range(n_obs)]).assign(
            N_best=np.where(X[:, 0] > 0, 10, 5))
        save_predictors(rec.model_supervised(system),
                        [fit_supervised_predictor(frame, seed=r, hidden=(4,), max_iter=50, horizons=(5, 10))
                         for r in range(cfg.collect.replicates)])


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A tiny study root after its evaluate stages, and what they wrote (before the clone is simulated)."""
    base = tmp_path_factory.mktemp("recordings")
    root = base / "root"
    # a few steps per episode and short horizons: the records' shape is what counts
    short = {**{s: {"max_steps": 8} for s in SYSTEMS}, "ablations": {"horizons": [5]},
             "headroom": {"rollout": {"horizons": [5, 10]}},
             "mpc": {"horizon_max": 10, **{s: {"jit": False} for s in SYSTEMS}}}
    params = write_params(base, tiny_raw(**short), "params.yaml")
    args = ["--params", str(params), "--root", str(root)]
    test_set_stage.main(args)
    cfg, rec = load_config(params), Records(root)
    _write_models(cfg, rec)
    for system in SYSTEMS:
        evaluate_fixed_horizons.main([*args, "--system", system])
    evaluate_horizon_policy.main(args)
    evaluate_baselines.main(args)
    evaluate_headroom.main(args)
    written = {(s, k): sorted(p.name for p in rec.recordings(s, k).iterdir()) for s in SYSTEMS for k in KINDS}
    for s in SYSTEMS:  # the step tables in git hold the sets the analysis reads, the scratch every set
        for k in KINDS:
            every, kept = pd.read_parquet(rec.all_steps(s, k)), pd.read_parquet(rec.steps(s, k))
            assert set(kept["set"]) == set(step_sets(k)) < set(every["set"])
            pd.testing.assert_frame_equal(kept, every[every["set"].isin(step_sets(k))].reset_index(drop=True))
    return root, params, written


def test_recordings_rebuild_the_test_set_records_of_a_clone(study, capsys):
    root, params, written = study
    rec = Records(root)
    before = {"reports": _md5s(rec.reports), "models": _md5s(rec.models)}
    for folder in ("eval", "recordings"):  # what a clone does not have
        shutil.rmtree(rec.data / folder)
    capsys.readouterr()
    recordings.main(["--params", str(params), "--root", str(root), "--strict"])
    out = capsys.readouterr().out
    for system in SYSTEMS:
        for kind in KINDS:
            assert f"{system} {kind}: " in out and f"identical to the test rows of {rec.episodes(system, kind)}" in out
            names = written[system, kind]
            assert sorted(p.name for p in rec.recordings(system, kind).iterdir()) == names and names
            assert not any(" " in name for name in names)
    assert "iterative_deepening_vf_r0_ep00.rrd" in written["cart_pendulum", "baselines"]
    assert {"reports": _md5s(rec.reports), "models": _md5s(rec.models)} == before  # inputs untouched
    assert not (root / recordings.SCRATCH).exists()


def test_a_missing_model_is_one_line_and_nothing_changes(study, capsys):
    root, params, _ = study
    rec = Records(root)
    actor = rec.model_rl_actor("collision_avoidance", 1)
    saved = actor.read_bytes()
    actor.unlink()
    try:
        before = _md5s(root)
        err = run_cli(capsys, recordings.main, ["--params", str(params), "--root", str(root)])
        one_line_error(err, str(actor), "no such SAC policy file")
        assert _md5s(root) == before
    finally:
        actor.write_bytes(saved)


def test_dvc_repro_on_a_clone_without_a_locked_output_says_what_it_needs(tmp_path, monkeypatch, capsys):
    """A stage under dvc whose locked output is neither in the workspace nor in the cache stops
    in one line; with the output present, in the cache, or under ``make study`` it runs."""
    out = "models/cart_pendulum/fixed"
    (tmp_path / "dvc.lock").write_text(f"schema: '2.0'\nstages:\n  collect_fixed_horizon@cart_pendulum:\n"
                                       f"    outs:\n    - path: {out}\n      md5: 0123456789abcdef.dir\n")
    (tmp_path / out).mkdir(parents=True)  # an empty folder is not the output
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    monkeypatch.setenv("DVC_STAGE", "collect_fixed_horizon@cart_pendulum")
    monkeypatch.delenv(RERUN_STUDY, raising=False)
    ran = []
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        cli(lambda: ran.append(1))
    assert exc.value.code == 2 and not ran
    one_line_error(capsys.readouterr().err, str(tmp_path / out), "git checkout", "make study")
    cache = tmp_path / ".dvc/cache/files/md5/01/23456789abcdef.dir"
    for make_it_run, undo in ((lambda: monkeypatch.setenv(RERUN_STUDY, "1"), lambda: monkeypatch.delenv(RERUN_STUDY)),
                              (lambda: (tmp_path / out / "x").write_text("x"), lambda: (tmp_path / out / "x").unlink()),
                              (lambda: (cache.parent.mkdir(parents=True), cache.write_text("{}")), cache.unlink)):
        make_it_run()
        cli(lambda: ran.append(1))
        undo()
    assert ran == [1, 1, 1]
    monkeypatch.setenv("DVC_STAGE", "another_stage")  # a stage without locked outputs runs
    cli(lambda: ran.append(1))
    assert len(ran) == 4
