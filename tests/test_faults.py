"""Faults a user meets, each probed on tiny inputs (issue 14).

Every probe checks the outcome a user sees: one line on stderr naming the file (the real
``--params`` name) and the key or field at fault, no traceback, a non-zero exit, every
file that existed before intact and nothing half-written. Interrupts: SIGINT/SIGTERM to a
pool stops it within seconds without orphaned workers, and a rerun resumes the finished jobs.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import zipfile
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import psutil
import pytest
import yaml

from ahmpc.config import SYSTEMS, ConfigError
from ahmpc.rollout.records import Records
from ahmpc.rollout.records import load_timings
from ahmpc.runtime.cli import InputError, cli
from ahmpc.runtime.files import atomic_file
from ahmpc.runtime.provenance import fingerprint
from ahmpc.runtime.resume import Partial
from ahmpc.runtime.timing import Timer
from ahmpc.stages import collect_fixed_horizon as collect_stage
from ahmpc.stages import evaluate_fixed_horizons as evaluate_stage
from ahmpc.stages import evaluate_horizon_policy as evaluate_rl_stage
from ahmpc.stages import make_episode_sets as test_set_stage
from ahmpc.systems import make_model
from ahmpc.tools.quick import MARKER, check_target, merge, prepare
from ahmpc.value_function import QuadraticValueFunction

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "params.yaml"
SRC = ROOT / "src"
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
       "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
HANG_S = 30  # a stopped pool exits long before this; only a hang reaches it

TINY = {
    "collect": {"horizons": [5, 10], "steps": 60, "replicates": 2, "workers": 1},
    "value_function": {"refit_every": 30, "min_samples": 20},
    "validation": {"episodes": 1},
    "test": {"episodes": 1},
    "evaluation": {"episodes": 1},
    "sac": {"seeds": [0, 1]},
    "learner": {"recipe": "defaults"},  # no screen runs here; a missing or bad recipe: tests/test_recipe.py
    "mpc": {s: {"jit": False} for s in SYSTEMS},
    "baselines": {"iterative_deepening": {"horizons": [5, 10], "vf_horizons": [10]},  # collected horizons only
                  "supervised": {"horizons": [5, 10], "episodes": 1, "max_iter": 100}},
}


def tiny_raw(**override) -> dict:
    return merge(merge(yaml.safe_load(PARAMS.read_text()), TINY), override)


def write_params(folder: Path, raw: dict, name: str = "other.yaml") -> Path:
    """A params file not called params.yaml: messages must name it."""
    path = folder / name
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def snapshot(root: Path) -> dict[str, str]:
    """The md5 of every file under ``root`` (a probe compares them before and after)."""
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))
            if p.is_file()}


def one_line_error(stderr: str, *names: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line, got:\n{stderr}"
    assert "Traceback" not in stderr
    for name in names:
        assert name in lines[0], f"{name!r} not named in: {lines[0]}"
    return lines[0]


def run_cli(capsys, main, argv: list[str]) -> str:
    """A stage's main through :func:`cli` as ``python -m`` runs it; returns its stderr."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        cli(lambda: main(argv))
    assert exc.value.code == 2
    return capsys.readouterr().err


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """A project root with real test sets, value functions of the right size and stand-ins for
    every output of the evaluate stages (which the probes must leave intact)."""
    base = tmp_path_factory.mktemp("faults")
    root = base / "root"
    params = write_params(base, tiny_raw())
    test_set_stage.main(["--params", str(params), "--root", str(root)])
    records = Records(root)
    from ahmpc.config import load_config

    cfg = load_config(params)
    for system in SYSTEMS:
        nz = make_model(cfg, system).nz
        for N in cfg.collect.horizons:
            for r in range(cfg.collect.replicates):
                QuadraticValueFunction.zero(nz).save(records.model_fixed_value_function(system, N, r))
        for kind in ("fixed", "rl"):
            for path in (records.steps(system, kind), records.episodes(system, kind),
                         records.recordings(system, kind) / "old_ep00.rrd"):
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(f"earlier output {path.name}".encode())
    return root


@pytest.fixture
def root(project, tmp_path) -> Path:
    copy = tmp_path / "root"
    shutil.copytree(project, copy)
    return copy


# ---------------------------------------------------------------------------- params


@pytest.mark.parametrize("dotted, value, key", [
    ("test.seed", -1, "test.seed"),
    ("collect.seed", -5, "collect.seed"),
    ("sac.seeds", [-1], "sac.seeds"),
    ("sac.seeds", [0, 0], "sac.seeds"),
    ("value_function.solver", "NOPE", "value_function.solver"),
    ("sac.policy_layers", [], "sac.policy_layers"),
    ("sac.learning_starts", 10 ** 6, "sac.learning_starts"),
    ("sac.batch_size", 10 ** 6, "sac.batch_size"),
    ("cart_pendulum.reference_high", 2.0, "cart_pendulum.reference_high"),
    ("workers.backend", "slurm", "workers.backend"),
])
def test_bad_value_is_one_line_naming_file_and_key(capsys, root, dotted, value, key):
    section, leaf = dotted.split(".")
    params = write_params(root.parent, tiny_raw(**{section: {leaf: value}}))
    before = snapshot(root)
    err = run_cli(capsys, test_set_stage.main, ["--params", str(params), "--root", str(root)])
    one_line_error(err, "other.yaml", f"'{key}'")
    assert snapshot(root) == before


def test_duplicate_yaml_key_is_named(capsys, root):
    params = write_params(root.parent, tiny_raw())
    params.write_text(params.read_text() + "test:\n  episodes: 3\n  seed: 1\n")  # a second `test:` section
    before = snapshot(root)
    err = run_cli(capsys, test_set_stage.main, ["--params", str(params), "--root", str(root)])
    one_line_error(err, "other.yaml", "duplicate key 'test'", "line")
    assert snapshot(root) == before


def test_truncated_params_file_is_named(capsys, root):
    params = write_params(root.parent, tiny_raw())
    text = params.read_text()
    params.write_text(text[: len(text) // 2] + "\nsac: {seeds: [0, 1")  # cut mid-file in an open list
    err = run_cli(capsys, collect_stage.main, ["--system", "cart_pendulum", "--params", str(params),
                                               "--root", str(root)])
    one_line_error(err, "other.yaml", "YAML")


def test_config_check_cli(tmp_path):
    good = write_params(tmp_path, tiny_raw(), "good.yaml")
    bad = write_params(tmp_path, tiny_raw(test={"seed": -1}), "bad.yaml")
    ok = subprocess.run([sys.executable, "-m", "ahmpc.config", "--check", "--params", str(good)],
                        capture_output=True, text=True, env=ENV)
    assert ok.returncode == 0, ok.stderr
    fail = subprocess.run([sys.executable, "-m", "ahmpc.config", "--check", "--params", str(bad)],
                          capture_output=True, text=True, env=ENV)
    assert fail.returncode == 2
    one_line_error(fail.stderr, "bad.yaml", "'test.seed'")


# ---------------------------------------------------------------------------- inputs


def _corrupt_test_set(path: Path, how: str) -> None:
    text = path.read_text()
    data = json.loads(text)
    if how == "truncated":
        path.write_text(text[: len(text) // 2])
    elif how == "missing_field":
        del data["episodes"][0]["references"]
        path.write_text(json.dumps(data))
    elif how == "empty":
        data["episodes"] = []
        path.write_text(json.dumps(data))
    elif how == "missing":
        path.unlink()


@pytest.mark.parametrize("how, names", [("truncated", ["not valid JSON"]),
                                        ("missing_field", ["'references'", "episodes[0]"]),
                                        ("empty", ["'episodes'"]),
                                        ("missing", ["not found"])])
def test_bad_test_set_is_named_and_nothing_is_touched(capsys, root, how, names):
    path = Records(root).test_set("cart_pendulum")
    _corrupt_test_set(path, how)
    before = snapshot(root)
    params = write_params(root.parent, tiny_raw())
    err = run_cli(capsys, evaluate_stage.main, ["--system", "cart_pendulum", "--params", str(params),
                                                "--root", str(root)])
    one_line_error(err, str(path), *names)
    assert snapshot(root) == before


def _set_field(path: Path, system_field: str, value) -> None:
    """Episode 0's ``field`` (``"x0"``, or ``"x0[0]"`` for one entry) of the set at ``path`` set to ``value``."""
    data = json.loads(path.read_text())
    field, _, index = system_field.partition("[")
    if index:
        data["episodes"][0][field][int(index.rstrip("]"))] = value
    else:
        data["episodes"][0][field] = value
    path.write_text(json.dumps(data))  # NaN is written as the JSON extension NaN, which json reads back


@pytest.mark.parametrize("system, field, value, names", [
    ("cart_pendulum", "x0[0]", float("nan"), ["'episodes[0].x0'", "non-finite"]),
    ("cart_pendulum", "x0", [0.1, 0.0, 0.2], ["'episodes[0].x0'", "shape (3,)"]),
    ("cart_pendulum", "references[1]", float("inf"), ["'episodes[0].references'", "non-finite"]),
    ("collision_avoidance", "obstacles", [[1.0, 2.0, float("nan")]] * 3, ["'episodes[0].obstacles'", "non-finite"]),
    ("collision_avoidance", "bias", [[0.0, 0.0, 0.0]], ["'episodes[0].bias'", "shape (1, 3)"]),
    ("collision_avoidance", "length", 20.5, ["'episodes[0].length'", "integer"]),
    ("collision_avoidance", "heading", "north", ["'episodes[0].heading'", "numbers"]),
])
def test_bad_episode_is_refused_before_any_solve(capsys, root, system, field, value, names):
    """Each set is checked against a freshly drawn episode: shapes, finiteness, integers."""
    path = Records(root).episode_set(system, "validation")
    _set_field(path, field, value)
    before = snapshot(root)
    err = run_cli(capsys, evaluate_stage.main, ["--system", system, "--params",
                                                str(write_params(root.parent, tiny_raw())), "--root", str(root)])
    one_line_error(err, str(path), *names)
    assert snapshot(root) == before


def test_nan_initial_state_ends_the_stage(root):
    """A NaN ``x0`` (valid JSON to Python) kept fatrop in its first iteration for ever; now the
    stage process refuses it and ends, through the real entry point."""
    path = Records(root).test_set("cart_pendulum")
    _set_field(path, "x0[0]", float("nan"))
    before = snapshot(root)
    proc = subprocess.run([sys.executable, "-m", "ahmpc.stages.evaluate_fixed_horizons", "--system", "cart_pendulum",
                           "--params", str(write_params(root.parent, tiny_raw())), "--root", str(root)],
                          capture_output=True, text=True, env=ENV, timeout=HANG_S * 4)
    assert proc.returncode == 2
    one_line_error(proc.stderr, str(path), "'episodes[0].x0'", "non-finite")
    assert snapshot(root) == before


@pytest.mark.parametrize("name, value", [("x0", [np.nan, 0, 0, 0]), ("x0", [0.0, 0.0, 0.0]),
                                         ("u_prev", [np.inf]), ("P_stage", None)])
def test_mpc_refuses_a_non_finite_state_before_solving(name, value):
    """The MPC itself (whatever calls it) refuses what would hang or crash the solver, naming the input."""
    from ahmpc.mpc import make_mpc

    mpc = make_mpc(tiny_cfg(), "cart_pendulum")
    N = 5
    inputs = {"x0": np.zeros(4), "u_prev": np.zeros(1), "P_stage": np.zeros((N + 1, 1))}
    inputs[name] = np.asarray(value, dtype=float) if value is not None else np.full((N + 1, 1), np.nan)
    with pytest.raises(ValueError, match=rf"cart_pendulum MPC, horizon {N}: {name} "):
        mpc.solve(N, inputs["x0"], inputs["u_prev"], inputs["P_stage"])
    record, _ = mpc.solve(N, np.zeros(4), np.zeros(1), np.zeros((N + 1, 1)))  # the MPC still serves
    assert record.success


def test_ipopt_wall_time_limit_is_a_failed_solve():
    """``mpc.<system>.max_wall_time_s`` is IPOPT's ``max_wall_time``; reaching it is a failed solve
    (a record, no exception), the same as reaching ``max_iter``."""
    from ahmpc.config import with_solver_options
    from ahmpc.mpc import make_mpc
    from ahmpc.mpc.ocp import solver_options

    cfg = tiny_cfg()
    mpc = make_mpc(with_solver_options(cfg, ["cart_pendulum"], solver="ipopt", fallback="none"), "cart_pendulum")
    assert solver_options("ipopt", mpc.cfg, mpc.ocp(10))["ipopt"]["max_wall_time"] == cfg.mpc.cart_pendulum.max_wall_time_s
    x0 = np.array([0.3, 0.0, 0.2, 0.0])
    ok, _ = mpc.solve(10, x0, np.zeros(1), np.zeros((11, 1)))
    limited = make_mpc(with_solver_options(cfg, ["cart_pendulum"], solver="ipopt", fallback="none",
                                           max_wall_time_s=1e-9), "cart_pendulum")
    record, _ = limited.solve(10, x0, np.zeros(1), np.zeros((11, 1)))
    assert ok.success and not record.success
    assert record.status == "Maximum_WallTime_Exceeded"


HUNG_SOLVE = textwrap.dedent("""
    import sys
    import numpy as np
    from ahmpc.config import config_from_dict, with_solver_options
    import yaml
    cfg = with_solver_options(config_from_dict(yaml.safe_load(open(sys.argv[1]))), ["cart_pendulum"],
                              max_wall_time_s=1.0)
    from ahmpc.mpc import make_mpc
    mpc = make_mpc(cfg, "cart_pendulum")
    import ahmpc.mpc.controller as controller
    controller.check_inputs = lambda *args, **kwargs: None  # let the NaN through: fatrop never returns from it
    mpc.solve(10, np.array([np.nan, 0.0, 0.1, 0.0]), np.zeros(1), np.zeros((11, 1)))
    print("returned")
""")


def test_a_solve_that_never_returns_ends_its_process(tmp_path):
    """fatrop has no time option: a solve still inside the solver at twice ``max_wall_time_s``
    ends its process (a pool then stops the stage) with one line, instead of hanging it."""
    script = tmp_path / "hung.py"
    script.write_text(HUNG_SOLVE)
    proc = subprocess.run([sys.executable, str(script), str(write_params(tmp_path, tiny_raw()))], env=ENV,
                          capture_output=True, text=True, timeout=HANG_S * 4)
    assert proc.returncode == 70 and "returned" not in proc.stdout
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "cart_pendulum's mpc_10" in errors[0] and "more than 2 s" in errors[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("how, value", [("nan", ".nan"), ("zero", "0.0")])
def test_bad_wall_time_limit_is_named(capsys, root, how, value):
    params = write_params(root.parent, tiny_raw())
    params.write_text(params.read_text().replace("max_wall_time_s: 60.0", f"max_wall_time_s: {value}", 1))
    before = snapshot(root)
    err = run_cli(capsys, test_set_stage.main, ["--params", str(params), "--root", str(root)])
    one_line_error(err, "other.yaml", "'mpc.cart_pendulum.max_wall_time_s'")
    assert snapshot(root) == before


@pytest.mark.parametrize("how", ["wrong_size", "missing", "garbage"])
def test_bad_value_function_is_named(capsys, root, how):
    path = Records(root).model_fixed_value_function("cart_pendulum", 5)
    if how == "wrong_size":  # a z of another dimension than the MPC's terminal cost takes
        QuadraticValueFunction.zero(make_model(tiny_cfg(), "cart_pendulum").nz + 1).save(path)
    elif how == "missing":
        path.unlink()
    else:
        path.write_text('{"P": [[1')
    before = snapshot(root)
    err = run_cli(capsys, evaluate_stage.main, ["--system", "cart_pendulum", "--params",
                                                str(write_params(root.parent, tiny_raw())), "--root", str(root)])
    one_line_error(err, str(path))
    assert snapshot(root) == before


def tiny_cfg():
    from ahmpc.config import config_from_dict

    return config_from_dict(tiny_raw())


class _Shaped(gym.Env):
    """Only the spaces of a horizon env (enough for SB3 to build and save a model)."""

    def __init__(self, n_obs: int):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def _save_model(path: Path, system: str) -> None:
    from stable_baselines3 import SAC

    from ahmpc.agents.sac import save_sac
    from ahmpc.envs import make_plant

    plant = make_plant(tiny_cfg(), system)
    model = SAC("MlpPolicy", _Shaped(plant.observation_space.shape[0] + plant.model.nu), seed=0, device="cpu",
                policy_kwargs={"net_arch": [4]}, buffer_size=10)
    save_sac(model, path, actor_only=True)


def _seed_value_functions(records: Records) -> None:
    """A value function of the right size in every SAC seed's folder of the cart-pendulum."""
    cfg = tiny_cfg()
    for s in cfg.sac.seeds:
        QuadraticValueFunction.zero(make_model(cfg, "cart_pendulum").nz).save(
            records.model_rl_value_function("cart_pendulum", s))


def test_other_systems_model_and_a_missing_seed_are_named(capsys, root):
    records = Records(root)
    _seed_value_functions(records)
    wrong = records.model_rl_actor("cart_pendulum", 0)
    _save_model(wrong, "collision_avoidance")
    # sac.backend sb3 whatever the study's: the models here are SB3's (the other backend's model is
    # test_sac_backends' test_model_of_the_other_backend_is_a_clear_error)
    params = write_params(root.parent, tiny_raw(sac={"backend": "sb3"}))
    args = ["--systems", "cart_pendulum", "--params", str(params), "--root", str(root)]
    before = snapshot(root)
    one_line_error(run_cli(capsys, evaluate_rl_stage.main, args), str(wrong), "another system")
    assert snapshot(root) == before
    # seed 0 right, seed 1 without a model: nothing of seed 0's evaluation is written either
    _save_model(wrong, "cart_pendulum")
    before = snapshot(root)
    missing = records.model_rl_actor("cart_pendulum", 1)
    one_line_error(run_cli(capsys, evaluate_rl_stage.main, args), str(missing), "no such SAC policy file")
    assert snapshot(root) == before


def test_actor_file_of_garbage_is_one_line(capsys, root):
    """An actor file whose bytes are no safetensors file (e.g. a pickle or torch archive put in its
    place) is refused in one line naming it, and nothing is written."""
    records = Records(root)
    _seed_value_functions(records)
    for s in tiny_cfg().sac.seeds:
        _save_model(records.model_rl_actor("cart_pendulum", s), "cart_pendulum")
    bad = records.model_rl_actor("cart_pendulum", 1)
    bad.write_bytes(b"\x80\x02garbage, not a safetensors file")
    params = write_params(root.parent, tiny_raw(sac={"backend": "sb3"}))
    before = snapshot(root)
    err = run_cli(capsys, evaluate_rl_stage.main, ["--systems", "cart_pendulum", "--params", str(params),
                                                   "--root", str(root)])
    one_line_error(err, str(bad))
    assert snapshot(root) == before


def test_figures_and_report_on_a_fresh_clone_are_one_line(tmp_path):
    """No records yet: one line naming the first missing file and its stage, and nothing written
    (no figures, no timing, no ``figures.interrupted.json``)."""
    params = write_params(tmp_path, tiny_raw())
    root = tmp_path / "clone"
    root.mkdir()
    for module in ("ahmpc.stages.figures", "ahmpc.stages.report"):
        proc = subprocess.run([sys.executable, "-m", module, "--params", str(params), "--root", str(root)],
                              capture_output=True, text=True, env=ENV)
        assert proc.returncode == 2, proc.stderr
        one_line_error(proc.stderr, "not found", "dvc repro")
        assert list(root.rglob("*")) == [], f"{module} left {list(root.rglob('*'))}"


def test_input_error_through_python_m(root):
    """The real entry point: exit status 2, one line, no traceback."""
    path = Records(root).test_set("collision_avoidance")
    _corrupt_test_set(path, "truncated")
    before = snapshot(root)
    proc = subprocess.run([sys.executable, "-m", "ahmpc.stages.evaluate_fixed_horizons", "--system",
                           "collision_avoidance", "--params", str(write_params(root.parent, tiny_raw())),
                           "--root", str(root)], capture_output=True, text=True, env=ENV)
    assert proc.returncode == 2
    one_line_error(proc.stderr, str(path), "not valid JSON")
    assert snapshot(root) == before


# ---------------------------------------------------------------------------- atomic outputs, partial folders


def test_atomic_file_keeps_the_old_file_on_failure(tmp_path):
    path = tmp_path / "table.csv"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_file(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash while writing")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]  # no temporary left


def test_timer_of_a_resumed_stage_counts_its_interrupted_runs(tmp_path):
    timing = Records(tmp_path).timing("stage")
    for _ in range(2):
        with pytest.raises(KeyboardInterrupt):
            with Timer(tmp_path, "stage"):
                time.sleep(0.05)
                raise KeyboardInterrupt
    assert not timing.exists()  # an interrupted stage has no timing of its own
    side = json.loads(timing.with_name("stage.interrupted.json").read_text())
    assert [r["ended_by"] for r in side] == ["KeyboardInterrupt", "KeyboardInterrupt"]
    with Timer(tmp_path, "stage"):
        time.sleep(0.05)
    data = json.loads(timing.read_text())
    assert len(data["interrupted_runs"]) == 2
    assert data["wall_s_total"] == pytest.approx(data["wall_s"] + sum(r["wall_s"] for r in side))
    assert data["wall_s_total"] >= 0.15
    assert not timing.with_name("stage.interrupted.json").exists()
    assert [{k: r[k] for k in ("stage", "wall_s", "floor_s")} for r in load_timings(tmp_path)] == [
        {"stage": "stage", "wall_s": data["wall_s_total"], "floor_s": None}]  # nothing solved: no floor
    assert data["floor_reason"].startswith("no MPC calls")


def test_a_stage_fingerprint_hashes_the_source_its_dvc_stage_depends_on():
    """Resume: changing the report code must not discard finished SAC runs (a stage's source is
    its ``src/ahmpc`` dependencies in dvc.yaml), while a change to code the stage runs must."""
    import yaml

    import ahmpc
    from ahmpc.runtime.provenance import stage_sources

    package = Path(ahmpc.__file__).parent
    every = sorted(package.rglob("*.py"))
    assert stage_sources(None) == every and stage_sources("no_such_stage") == every
    stages = yaml.safe_load((package.parent.parent / "dvc.yaml").read_text())["stages"]
    for stage in ("collect_fixed_horizon", "evaluate_fixed_horizons", "train_horizon_policy",
                  "evaluate_horizon_policy", "evaluate_baselines"):
        files = stage_sources(stage)
        assert package / "stages" / f"{stage}.py" in files and package / "value_function.py" in files
        assert package / "evaluation" / "markdown.py" not in files  # report code only
        listed = {package.parent.parent / d for d in stages[stage]["deps"]}
        assert all(any(f == d or d in f.parents for d in listed) for f in files)  # nothing beyond dvc.yaml


def test_partial_keeps_finished_jobs_only_while_the_fingerprint_matches(tmp_path):
    cfg = tiny_cfg()
    out = tmp_path / "fixed" / "cart_pendulum"
    inputs = tmp_path / "input.json"
    inputs.write_text("1")
    stamp = fingerprint(cfg, [inputs])
    p = Partial(out, stamp)
    p.finish("N5", {"a.txt": b"done"})
    (p.path / ".N10.tmp").mkdir()  # a job that died while being stored
    p = Partial(out, fingerprint(cfg, [inputs]))
    assert p.done("N5") and not p.done("N10")
    assert not (p.path / ".N10.tmp").exists()
    inputs.write_text("2")  # an input changed: nothing is reused
    assert fingerprint(cfg, [inputs]) != stamp
    p = Partial(out, fingerprint(cfg, [inputs]))
    assert not p.done("N5")
    other = config_with_steps(cfg, cfg.collect.steps + 1)  # the config changed: nothing is reused
    assert fingerprint(other, [inputs]) != fingerprint(cfg, [inputs])
    p.finish("N5", {"a.txt": b"new"})
    out.mkdir(parents=True)
    (out / "stale.txt").write_text("old result")
    p.publish()
    assert not p.path.exists() and (out / "N5" / "a.txt").read_bytes() == b"new"
    assert not (out / "stale.txt").exists() and not (out / Partial.STAMP).exists()


def test_stale_partial_of_a_killed_run_is_resumed_never_an_oserror(tmp_path):
    """What a killed run leaves: a job stored completely, one half-stored, one stored again by a
    rerun (the ``Directory not empty`` of a rename onto it), and its lock file."""
    stamp = fingerprint(tiny_cfg())
    out = tmp_path / "fixed" / "cart_pendulum"
    first = Partial(out, stamp)
    first.finish("r0/N5", {"a.txt": b"first"})
    (first.path / ".r0_N10.tmp").mkdir()
    (first.path / ".r0_N10.tmp" / "half.txt").write_text("half")
    first.release()  # as the kernel does when the run is killed
    again = Partial(out, stamp)
    assert again.done("r0/N5") and not again.done("r0/N10") and not (again.path / ".r0_N10.tmp").exists()
    again.finish("r0/N5", {"a.txt": b"second"})  # onto the existing, non-empty job folder
    assert (again.job("r0/N5") / "a.txt").read_bytes() == b"second"
    again.publish()
    assert (out / "r0" / "N5" / "a.txt").read_bytes() == b"second"
    assert sorted(p.name for p in out.rglob("*")) == ["N5", "a.txt", "r0"]  # no lock, no stamp in the output


HOLD_PARTIAL = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from ahmpc.runtime.resume import Partial
    Partial(Path(sys.argv[1]), "stamp")
    print("held", flush=True)
    time.sleep(300)
""")


def test_partial_in_use_by_a_live_run_is_refused(tmp_path):
    """A second run of a stage while the first still works on its ``.partial`` (dvc killed, its
    stage not yet stopped): one line naming the folder and the pid, nothing of the first touched."""
    out = tmp_path / "fixed" / "cart_pendulum"
    script = tmp_path / "hold.py"
    script.write_text(HOLD_PARTIAL)
    holder = subprocess.Popen([sys.executable, str(script), str(out)], env=ENV, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        (out.with_name(out.name + ".partial") / "r0").mkdir()
        before = snapshot(tmp_path)
        with pytest.raises(InputError, match=rf"cart_pendulum\.partial.* in use by another run .*pid {holder.pid}"):
            Partial(out, "another stamp")
        assert snapshot(tmp_path) == before
    finally:
        holder.kill()
        holder.wait()
    assert Partial(out, "stamp").done("r0")  # the holder is gone: free again, its finished job kept


def config_with_steps(cfg, steps: int):
    import dataclasses

    return dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, steps=steps))


# ---------------------------------------------------------------------------- interrupts

POOL_SCRIPT = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from ahmpc.runtime.cli import cli
    from ahmpc.runtime.pool import run_pool

    def job(i, folder):
        tmp = Path(folder, f"{i}.tmp")
        tmp.write_text(str(os.getpid()))
        tmp.rename(Path(folder, f"{i}.pid"))  # the test reads a .pid as soon as it exists: never half-written
        time.sleep(300)
        return i

    if __name__ == "__main__":
        cli(lambda: run_pool(job, [(i, sys.argv[1]) for i in range(6)], 2, "sleep"))
""")


def _start_pool(tmp_path: Path) -> tuple[subprocess.Popen, list[int]]:
    script = tmp_path / "pool.py"
    script.write_text(POOL_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)], env=ENV, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + HANG_S
    while len(list(tmp_path.glob("*.pid"))) < 2:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the pool never started its jobs"
        time.sleep(0.1)
    return proc, [int(p.read_text()) for p in tmp_path.glob("*.pid")]


def _gone(pids: list[int]) -> bool:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        alive = [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        if not alive:
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("sig, to_group", [(signal.SIGTERM, False), (signal.SIGINT, True), (signal.SIGHUP, False),
                                           (signal.SIGINT, False)])
def test_signal_stops_pool_without_orphans(tmp_path, sig, to_group):
    """SIGTERM to the stage (as dvc or a scheduler sends), SIGINT to its group (Ctrl-C), SIGHUP
    (a closed terminal), SIGINT to the stage alone."""
    proc, workers = _start_pool(tmp_path)
    assert len(workers) == 2 and proc.pid not in workers
    if to_group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    _, err = proc.communicate(timeout=HANG_S)  # raises TimeoutExpired if the stage hangs
    assert proc.returncode == 128 + sig
    assert "interrupted" in err and "Traceback" not in err
    assert _gone(workers), "pool workers outlived the stage"
    assert len(list(tmp_path.glob("*.pid"))) == 2, "queued jobs ran after the interrupt"


FAILING_POOL = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from ahmpc.runtime.cli import cli
    from ahmpc.runtime.files import write_files
    from ahmpc.runtime.pool import run_pool

    def job(i, folder, how):
        Path(folder, f"{i}.tmp").write_text(str(os.getpid()))
        Path(folder, f"{i}.tmp").rename(Path(folder, f"{i}.pid"))
        if i == 0:
            while len(list(Path(folder).glob("*.pid"))) < 2:  # both workers busy
                time.sleep(0.05)
            if how == "raises":
                raise ValueError("a job's bug")
            if how == "store_fails":
                return i
        time.sleep(300)
        return i

    def store(i, result):
        write_files(Path("/dev"), {"full": b"a result"})  # a full disk: ENOSPC, in the stage process

    if __name__ == "__main__":
        folder, how = sys.argv[1], sys.argv[2]
        cli(lambda: run_pool(job, [(i, folder, how) for i in range(6)], 2, "probe",
                             on_done=store if how == "store_fails" else None))
""")


@pytest.mark.parametrize("how", ["raises", "store_fails", "worker_killed"])
def test_failure_stops_the_pool_in_one_line(tmp_path, how):
    """A job's exception, an error of the stage process while storing a result (ENOSPC) or a
    worker killed from outside: the queue is cancelled, the workers stopped, one line, exit 1."""
    script = tmp_path / "pool.py"
    script.write_text(FAILING_POOL)
    pids = tmp_path / "pids"
    pids.mkdir()
    before = snapshot(tmp_path)
    proc = subprocess.Popen([sys.executable, str(script), str(pids), how], env=ENV, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + HANG_S
    while len(list(pids.glob("*.pid"))) < 2:
        assert proc.poll() is None or how != "worker_killed", proc.communicate()
        assert time.monotonic() < deadline, "the pool never started its jobs"
        time.sleep(0.05)
    workers = [int(p.read_text()) for p in pids.glob("*.pid")]
    if how == "worker_killed":
        os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 1, err
    expected = {"raises": ["[probe] job 1 of 6 failed", "ValueError: a job's bug"],
                "store_fails": ["[probe]", "No space left on device", "/dev/full"],
                "worker_killed": ["[probe]", "worker process", "died"]}[how]
    line = one_line_error(err, *expected)
    assert "queued jobs cancelled" in line
    started = [int(p.read_text()) for p in pids.glob("*.pid")]
    assert _gone(started), "pool workers outlived the stage"
    # the worker of job 0 may take the next job before the stage stops it; none after that
    assert len(started) <= 3, "queued jobs ran after the failure"
    assert {k: v for k, v in snapshot(tmp_path).items() if not k.startswith("pids")} == before


def test_a_second_signal_while_stopping_leaves_no_worker(tmp_path):
    """Ctrl-C reaches the stage and a wrapper forwards a SIGTERM right after: the stage stops once,
    its workers included (a second interrupt in the middle of stopping them once left them running
    and the stage waiting for them at exit)."""
    proc, workers = _start_pool(tmp_path)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=HANG_S)
    # stopped by the first (128 + SIGINT), or ended silently by the second once the stop was done
    assert proc.returncode in (128 + signal.SIGINT, -signal.SIGTERM), err
    assert "Traceback" not in err and err.count("interrupted (SIGINT)") == 1
    assert _gone(workers)


def test_workers_die_with_their_parent(tmp_path):
    proc, workers = _start_pool(tmp_path)
    proc.kill()  # SIGKILL: the stage cannot clean up; the workers must notice
    proc.communicate(timeout=HANG_S)
    assert _gone(workers)


RESUMABLE = {  # stage module, its arguments, the folder it publishes, the job finished first, the job after
    "collect": ("ahmpc.stages.collect_fixed_horizon", ["--system", "cart_pendulum"],
                lambda r: r.fixed_dir("cart_pendulum"), "r0/N10", "r1/N10"),
    "train": ("ahmpc.stages.train_horizon_policy", ["--systems", "cart_pendulum"],
              lambda r: r.rl_dir("cart_pendulum"), "seed0", "seed1"),
}
TINY_SAC = {"total_steps": 40, "eval_every": 20, "learning_starts": 10, "batch_size": 8, "workers": 1}


@pytest.mark.parametrize("stage", sorted(RESUMABLE))
def test_interrupted_stage_resumes_its_finished_jobs(tmp_path, stage):
    module, extra, out_of, first, second = RESUMABLE[stage]
    params = write_params(tmp_path, tiny_raw(sac=TINY_SAC))
    root = tmp_path / "root"
    args = [sys.executable, "-m", module, *extra, "--params", str(params), "--root", str(root)]
    if stage == "train":
        subprocess.run([sys.executable, "-m", "ahmpc.stages.make_episode_sets", "--params", str(params),
                        "--root", str(root)], env=ENV, check=True, capture_output=True)
    out = out_of(Records(root))
    partial = out.with_name(out.name + ".partial")
    proc = subprocess.Popen(args, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not (partial / first).is_dir():  # one job at a time (workers 1): the first is done, the second runs
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=HANG_S)
    if proc.returncode == 0:
        pytest.skip("the second job finished before the signal arrived")
    assert proc.returncode == 128 + signal.SIGTERM, err
    kept = snapshot(partial / first)
    assert not out.exists()  # nothing half-published
    rerun = subprocess.run(args, env=ENV, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    assert "resuming: " in rerun.stdout and str(partial) in rerun.stdout
    assert snapshot(out / first) == kept  # byte for byte, its wall time and model included: not rerun
    assert (out / second).is_dir() and not partial.exists()


# ---------------------------------------------------------------------------- quick profile folder


def _project_copy(tmp_path: Path) -> Path:
    project = tmp_path / "home" / "me" / "ahmpc"
    project.mkdir(parents=True)
    for name in ("params.yaml", "params_quick.yaml", "dvc.yaml"):
        shutil.copy2(ROOT / name, project / name)
    (project / ".git").mkdir()
    (project / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    return project


@pytest.mark.parametrize("where", ["parent", "project", "inside", "unmarked", "home"])
def test_quick_refuses_a_folder_it_did_not_create(tmp_path, monkeypatch, where):
    project = _project_copy(tmp_path)
    (project.parent / "unrelated.txt").write_text("mine")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    target = {"parent": project.parent, "project": project, "inside": project / "data",
              "unmarked": tmp_path / "stuff", "home": tmp_path / "home"}[where]
    if where == "unmarked":
        target.mkdir()
        (target / "thesis.tex").write_text("years of work")
    before = snapshot(tmp_path)
    with pytest.raises(SystemExit) as exc:
        prepare(project, target)
    assert str(exc.value).startswith("error: --dir") and "\n" not in str(exc.value)
    assert snapshot(tmp_path) == before


def test_quick_recreates_only_its_own_folder(tmp_path):
    project = _project_copy(tmp_path)
    target = tmp_path / "scratch"
    prepare(project, target)
    assert (target / MARKER).is_file() and (target / "params.yaml").is_file()
    (target / "leftover").write_text("from the last run")
    prepare(project, target)  # its own folder: recreated
    assert not (target / "leftover").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    check_target(project, empty)  # an empty folder is fine


def test_quick_checks_its_params_before_deleting_anything(tmp_path):
    project = _project_copy(tmp_path)
    target = tmp_path / "scratch"
    prepare(project, target)
    (project / "params_quick.yaml").write_text("sac:\n  seedz: [0]\n")  # a typo in the overrides
    before = snapshot(tmp_path)
    with pytest.raises(ConfigError, match=r"params_quick\.yaml: unknown key 'sac\.seedz'"):
        prepare(project, target)
    assert snapshot(tmp_path) == before  # the last quick run is still there


# ---------------------------------------------------------------------------- whole process trees
# Every entry point started in a session of its own; after the signal no process of that session
# may be left (ps via psutil), whatever process groups the tools made inside it.

TREE_ENV = {**ENV, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
START_S = 180  # dvc and spawned workers start slowly on a loaded machine


def _pool_stage(folder: Path) -> tuple[str, Path]:
    """The command of a stage whose two workers sleep (:data:`POOL_SCRIPT`) and the folder where
    its jobs write their pids."""
    folder.mkdir(parents=True, exist_ok=True)
    script, pids = folder / "pool.py", folder / "pids"
    script.write_text(POOL_SCRIPT)
    pids.mkdir()
    return f"python {script} {pids}", pids


def _session(sid: int) -> list[psutil.Process]:
    """Every live (not zombie) process of session ``sid``."""
    out = []
    for p in psutil.process_iter():
        try:
            if os.getsid(p.pid) == sid and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except (psutil.NoSuchProcess, ProcessLookupError, PermissionError):
            pass
    return out


def _left_after(proc: subprocess.Popen, wait_s: float = HANG_S) -> list[str]:
    """The command lines of the processes of ``proc``'s session still alive after ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while (left := _session(proc.pid)) and time.monotonic() < deadline:
        time.sleep(0.2)
    names = []
    for p in left:
        try:
            names.append(" ".join(p.cmdline())[:120])
        except psutil.NoSuchProcess:
            pass
    for p in left:  # the test cleans up what the code under test left
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
    return names


def _as_from_a_terminal() -> None:
    """The stop signals' default actions, as a command typed in a terminal has them (a test run
    under ``nohup`` would otherwise pass on an ignored SIGHUP to dvc, which then outlives it)."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM, signal.SIGHUP})


def _start_tree(cmd: list[str], cwd: Path, pids: Path, env: dict | None = None) -> subprocess.Popen:
    """``cmd`` in a new session, as from a terminal, returned once both pool workers run their jobs."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=env or TREE_ENV, start_new_session=True, preexec_fn=_as_from_a_terminal,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + START_S
    while len(list(pids.glob("*.pid"))) < 2:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            out, err = proc.communicate()
            _left_after(proc, 0)
            pytest.fail(f"the jobs never started (exit {proc.returncode}):\n{out}\n{err}")
        time.sleep(0.2)
    return proc


def _signal(proc: subprocess.Popen, sig: int, to_group: bool) -> tuple[str, str]:
    os.killpg(proc.pid, sig) if to_group else proc.send_signal(sig)
    return proc.communicate(timeout=HANG_S)


def _dvc_project(folder: Path, cmd: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "dvc.yaml").write_text(yaml.safe_dump({"stages": {"jobs": {"cmd": cmd}}}))
    for c in (["git", "init", "-q"], [sys.executable, "-m", "dvc", "init", "-q"],
              [sys.executable, "-m", "dvc", "config", "core.analytics", "false"]):
        subprocess.run(c, cwd=folder, env=TREE_ENV, check=True, capture_output=True)
    return folder


def _quick_project(folder: Path, cmd: str) -> Path:
    """A project the quick tool can copy: the real params and sources, a one-stage dvc.yaml."""
    folder.mkdir(parents=True)
    for name in ("params.yaml", "params_quick.yaml"):
        shutil.copy2(ROOT / name, folder / name)
    shutil.copytree(SRC, folder / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    (folder / "dvc.yaml").write_text(yaml.safe_dump({"stages": {"jobs": {"cmd": cmd}}}))
    return folder


@pytest.mark.parametrize("shell", ["/bin/sh", "/bin/bash"])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_signal_to_dvc_repro_stops_its_stage(tmp_path, sig, shell):
    """dvc ends at once on SIGTERM without stopping the command it runs: the stage sees its parent
    go and stops its workers itself, also when dvc's shell ($SHELL; dash does not replace itself
    with the command) stays alive between them."""
    if not Path(shell).exists():
        pytest.skip(f"no {shell}")
    cmd, pids = _pool_stage(tmp_path / "stage")
    project = _dvc_project(tmp_path / "project", cmd)
    proc = _start_tree([sys.executable, "-m", "dvc", "repro"], project, pids, env={**TREE_ENV, "SHELL": shell})
    _signal(proc, sig, to_group=False)
    assert _left_after(proc) == []
    assert len(list(pids.glob("*.pid"))) == 2, "queued jobs ran after the stop"


@pytest.mark.parametrize("sig, to_group", [(signal.SIGTERM, False), (signal.SIGINT, True), (signal.SIGHUP, False)])
def test_signal_to_quick_stops_the_pipeline(tmp_path, sig, to_group):
    """SIGTERM or SIGHUP to the tool, SIGINT to its group (Ctrl-C): dvc, the stage and its workers
    (in a process group of their own) are stopped; one line, exit status 128 + signal."""
    cmd, pids = _pool_stage(tmp_path / "stage")
    project = _quick_project(tmp_path / "project", cmd)
    target = tmp_path / "scratch"
    proc = _start_tree([sys.executable, "-m", "ahmpc.tools.quick", "--project", str(project), "--dir", str(target)],
                       tmp_path, pids)
    _, err = _signal(proc, sig, to_group)
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"[quick] stopped by {signal.Signals(sig).name}") and "rerun of quick starts afresh" in last
    assert "resumed by a rerun" not in last
    assert _left_after(proc) == []


def test_quick_refuses_a_folder_another_run_holds(tmp_path):
    cmd, pids = _pool_stage(tmp_path / "stage")
    project = _quick_project(tmp_path / "project", cmd)
    target = tmp_path / "scratch"
    quick = [sys.executable, "-m", "ahmpc.tools.quick", "--project", str(project), "--dir", str(target)]
    first = _start_tree(quick, tmp_path, pids)
    before = snapshot(target / "src")
    second = subprocess.run(quick, cwd=tmp_path, env=TREE_ENV, capture_output=True, text=True, timeout=HANG_S)
    assert second.returncode != 0
    one_line_error(second.stderr, str(target), "in use by another quick run", f"pid {first.pid}")
    assert first.poll() is None and snapshot(target / "src") == before  # the first run goes on untouched
    _signal(first, signal.SIGTERM, to_group=False)
    assert _left_after(first) == []
    prepare(project, target)  # its lock ended with it: the folder is free again


def test_failed_pipeline_in_quick_is_one_line(tmp_path):
    project = _quick_project(tmp_path / "project", "python -c 'raise SystemExit(3)'")
    proc = subprocess.run([sys.executable, "-m", "ahmpc.tools.quick", "--project", str(project), "--dir",
                           str(tmp_path / "scratch")], cwd=tmp_path, env=TREE_ENV, capture_output=True, text=True,
                          timeout=START_S)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and "CalledProcessError" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: `dvc repro`") and "failed with exit status" in last, proc.stderr


def _make(*args: str) -> list[str]:
    make = shutil.which("make")
    if make is None:
        pytest.skip("no make on this machine")
    return [make, "--no-print-directory", *args]


def _timed_step(work: Path, cmd: str) -> list[str]:
    """make running ``cmd`` as a step of `make study` (the Makefile's ``timed``)."""
    work.mkdir()
    (work / "Makefile").write_text(f"include {ROOT / 'Makefile'}\nprobe:\n\t$(call timed,probe,{cmd})\n")
    return _make("-f", str(work / "Makefile"), "probe")


def _last_step(work: Path) -> dict:
    return json.loads((work / "reports" / "timings" / "make_study.jsonl").read_text().splitlines()[-1])


@pytest.mark.parametrize("sig, to_group", [(signal.SIGTERM, False), (signal.SIGINT, True), (signal.SIGHUP, True)])
def test_signal_to_make_stops_a_timed_step(tmp_path, sig, to_group):
    """SIGTERM to make, which passes it on to the recipe's shell alone: the shell forwards it.
    Ctrl-C or a hangup (SIGINT or SIGHUP to the group): the command hears it with the group and
    the shell only waits. Either way the stage hears one signal, stops once, and the step's line
    records its exit status."""
    cmd, pids = _pool_stage(tmp_path / "stage")
    work = tmp_path / "work"
    proc = _start_tree(_timed_step(work, cmd), work, pids)
    _, err = _signal(proc, sig, to_group)
    assert proc.returncode != 0
    assert _left_after(proc) == []
    heard = sig if to_group else signal.SIGTERM
    assert err.count("interrupted (") == 1 and f"interrupted ({heard.name})" in err, err
    line = _last_step(work)
    assert line["step"] == "probe" and line["exit"] == 128 + heard


@pytest.mark.parametrize("code", [0, 3])
def test_timed_step_records_its_commands_exit_status(tmp_path, code):
    work = tmp_path / "work"
    proc = subprocess.run(_timed_step(work, f"python -c 'raise SystemExit({code})'"), cwd=work, env=TREE_ENV,
                          capture_output=True, text=True, timeout=HANG_S)
    assert (proc.returncode == 0) == (code == 0), proc.stderr
    line = _last_step(work)
    assert line["step"] == "probe" and line["exit"] == code and line["wall_s"] > 0


def test_signal_to_make_quick_stops_the_pipeline(tmp_path):
    cmd, pids = _pool_stage(tmp_path / "stage")
    project = _quick_project(tmp_path / "project", cmd)
    shutil.copy2(ROOT / "Makefile", project / "Makefile")
    target = tmp_path / "scratch"
    proc = _start_tree(_make("-o", "install", f"PY={sys.executable}", f"QUICK_DIR={target}", "quick"), project, pids)
    _, err = _signal(proc, signal.SIGTERM, to_group=False)
    assert proc.returncode != 0
    assert "[quick] stopped by SIGTERM" in err and "Traceback" not in err
    assert _left_after(proc) == []


def test_a_group_of_zombies_is_gone():
    """A stopped group whose processes wait to be reaped (an init that reaps late) is gone: the
    wrappers do not wait their whole grace time for it."""
    from ahmpc.supervise import _group_alive

    child = subprocess.Popen([sys.executable, "-c", "pass"], process_group=0)
    deadline = time.monotonic() + HANG_S
    while psutil.Process(child.pid).status() != psutil.STATUS_ZOMBIE:  # ended, not reaped: a zombie of ours
        assert time.monotonic() < deadline, "the child never ended"
        time.sleep(0.05)
    try:
        assert not _group_alive(child.pid)
    finally:
        child.wait()
    running = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], process_group=0)
    try:
        assert _group_alive(running.pid)
    finally:
        running.kill()
        running.wait()
