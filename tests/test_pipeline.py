"""Test sets, replay, seed streams and the first three stages end to end on tiny budgets (docs/design.md, section 5)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from ahmpc.agents import FixedHorizon
from ahmpc.collect import collect_fixed_horizon
from ahmpc.config import SYSTEMS, ConfigError, load_config
from ahmpc.envs import make_plant
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.logging.rerun import read_entity_counts
from ahmpc.mpc import make_mpc
from ahmpc.rollout.episode_sets import draw_test_set, load_test_set, save_test_set
from ahmpc.rollout.episode_sets import episode_set_path as set_path
from ahmpc.rollout.evaluate import evaluate_policy, run_episode
from ahmpc.seeding import episode_seeds, seed_sequence
from ahmpc.stages import collect_fixed_horizon as collect_stage
from ahmpc.stages import evaluate_fixed_horizons as evaluate_stage
from ahmpc.stages import make_episode_sets as test_set_stage
from ahmpc.tools.quick import merge
from ahmpc.value_function import QuadraticValueFunction

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
pytestmark = [pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning"),
              pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning"),
              pytest.mark.filterwarnings("ignore:value function fit:RuntimeWarning")]
TIMING_COLUMNS = ["solve_time_s"]  # measured wall time: the one thing allowed to differ


@pytest.fixture(scope="module")
def cfg(cfg):
    base = cfg  # the session's configuration (conftest.py)
    return dataclasses.replace(base, test=dataclasses.replace(base.test, episodes=2))


@pytest.fixture(scope="module")
def mpcs(cfg):
    return {s: make_mpc(cfg, s) for s in SYSTEMS}


def _flat(spec: dict) -> np.ndarray:
    """All random quantities of an episode spec in one vector."""
    return np.concatenate([np.asarray(spec[k], dtype=float).ravel() for k in sorted(spec)])


def _initial_state(spec: dict, system: str) -> np.ndarray:
    """Cart-pendulum: the drawn ``x0``; collision avoidance always starts at the origin."""
    return np.asarray(spec["x0"], dtype=float) if system == "cart_pendulum" else np.zeros(3)


def _assert_specs_equal(a: dict, b: dict, msg: str = ""):
    assert a.keys() == b.keys(), msg
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k], dtype=float), np.asarray(b[k], dtype=float), err_msg=f"{msg} {k}")


# ---------------------------------------------------------------- stored test sets


def test_stored_test_set_replays_identically(cfg, mpcs, tmp_path):
    drawn = draw_test_set(cfg, "cart_pendulum")
    assert len(drawn) == 2
    path = set_path(tmp_path, "cart_pendulum")
    save_test_set(drawn, path, "cart_pendulum", cfg.test.seed)
    assert json.loads(path.read_text())["seed"] == cfg.test.seed
    loaded = load_test_set(path, "cart_pendulum")
    for d, l in zip(drawn, loaded, strict=True):
        _assert_specs_equal(d, l, "save/load round trip")
    with pytest.raises(ValueError, match="collision_avoidance"):
        load_test_set(path, "collision_avoidance")
    # the same draw again (the seed alone fixes it)
    for d, again in zip(drawn, draw_test_set(cfg, "cart_pendulum"), strict=True):
        _assert_specs_equal(d, again, "redraw")

    labels = {"policy": "N=10", "vf": False}
    steps_a, eps_a = evaluate_policy(make_horizon_env(cfg, "cart_pendulum", mpc=mpcs["cart_pendulum"]),
                                     FixedHorizon(10), loaded, labels)
    # a second env (fresh plant and MPC), and a plant that first ran some other episode
    env_b = make_horizon_env(cfg, "cart_pendulum", mpc=make_mpc(cfg, "cart_pendulum"))
    env_b.reset(seed=12345)
    env_b.step_horizon(3)
    steps_b, eps_b = evaluate_policy(env_b, FixedHorizon(10), load_test_set(path, "cart_pendulum"), labels)
    assert len(steps_a) == eps_a.steps.sum() and len(eps_a) == 2
    pd.testing.assert_frame_equal(steps_a.drop(columns=TIMING_COLUMNS), steps_b.drop(columns=TIMING_COLUMNS))
    pd.testing.assert_frame_equal(eps_a.drop(columns=["mean_solve_time_ms"]), eps_b.drop(columns=["mean_solve_time_ms"]))


@pytest.mark.parametrize("system", SYSTEMS)
def test_two_policies_see_the_same_episodes(cfg, mpcs, system):
    episodes = draw_test_set(cfg, system)
    env = make_horizon_env(cfg, system, mpc=mpcs[system])
    seen = {}
    for N in (5, 20):
        seen[N] = []
        for spec in episodes:
            rows, summary, _ = run_episode(env, FixedHorizon(N), spec)
            first = rows[0]
            x_first = np.array([first[f"x{i}"] for i in range(env.plant.model.nx)])
            seen[N].append((dict(env.plant.episode), x_first, first.get("reference"),
                            np.array([[r[f"x{i}"] for i in range(env.plant.model.nx)] for r in rows])))
            assert first["t"] == 0 and all(r["N"] == N for r in rows)
    for i, spec in enumerate(episodes):
        (ep5, x5, ref5, traj5), (ep20, x20, ref20, traj20) = seen[5][i], seen[20][i]
        _assert_specs_equal(ep5, ep20, f"episode {i}: the two policies")
        _assert_specs_equal(ep5, spec, f"episode {i}: policy vs test set")
        np.testing.assert_array_equal(x5, x20)
        np.testing.assert_array_equal(x5, _initial_state(spec, system))
        assert ref5 == ref20
        if system == "cart_pendulum":
            assert ref5 == spec["references"][0]
        # and the policies did act differently afterwards (the comparison is not vacuous)
        n = min(len(traj5), len(traj20))
        assert n > 2 and not np.array_equal(traj5[:n], traj20[:n])
    # different test episodes really differ
    assert not np.array_equal(_flat(episodes[0]), _flat(episodes[1]))


def test_test_stream_is_disjoint_from_data_collection(cfg):
    """The same numeric seed for test set and data collection still gives other episodes."""
    seed = 777
    c = dataclasses.replace(cfg, test=dataclasses.replace(cfg.test, seed=seed, episodes=5),
                            collect=dataclasses.replace(cfg.collect, seed=seed))
    for system in SYSTEMS:
        tests = [_flat(e) for e in draw_test_set(c, system)]
        plant = make_plant(c, system)
        for N in c.collect.horizons[:3]:
            for s in episode_seeds(seed_sequence(seed, "collect", system, N), 5):
                plant.reset(seed=s)
                flat = _flat(plant.episode)
                continuous = flat[flat != np.round(flat)]  # integer draws (lengths) may coincide by chance
                assert continuous.size > 0
                assert not any(np.isin(continuous, t).any() for t in tests), (system, N)  # no shared draw
        # another test seed gives another test set
        other = dataclasses.replace(c, test=dataclasses.replace(c.test, seed=seed + 1))
        assert not np.array_equal(_flat(draw_test_set(other, system)[0]), tests[0])
    # the collection code uses exactly that stream: its first state is the first seed's reset
    res = collect_fixed_horizon(c, "cart_pendulum", 5, steps=1, progress=False)
    first_seed = episode_seeds(seed_sequence(seed, "collect", "cart_pendulum", 5), 1)[0]
    _, info = make_plant(c, "cart_pendulum").reset(seed=first_seed)
    np.testing.assert_array_equal(res.transitions[[f"z{i}" for i in range(4)]].to_numpy()[0], info["x"])


# ----------------------------------------------------------------- stages, tiny budgets

TINY = {
    "collect": {"horizons": [5, 10], "steps": 200, "replicates": 2, "workers": 1},
    "value_function": {"refit_every": 100, "min_samples": 50},
    "test": {"episodes": 2},
    "validation": {"episodes": 1}, "evaluation": {"episodes": 1},
    "recordings": {"rerun": True},
    "mpc": {s: {"jit": False} for s in SYSTEMS},  # as the session's cfg: nothing compiled
    "baselines": {"iterative_deepening": {"horizons": [5, 10], "vf_horizons": [10]},  # collected horizons only
                  "supervised": {"horizons": [5, 10], "episodes": 1, "max_iter": 100}},
}


def _write_params(path: Path, override: dict) -> Path:
    merged = merge(yaml.safe_load(PARAMS.read_text()), override)
    path.write_text(yaml.safe_dump(merged, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    base = tmp_path_factory.mktemp("pipeline")
    params = _write_params(base / "params.yaml", TINY)
    root = base / "root"
    args = ["--params", str(params), "--root", str(root)]
    test_set_stage.main(args)
    for system in SYSTEMS:
        collect_stage.main(["--system", system] + args)
        evaluate_stage.main(["--system", system] + args)
    return root


def test_stage_make_episode_sets(pipeline):
    for system in SYSTEMS:
        episodes = load_test_set(set_path(pipeline, system), system)
        assert len(episodes) == TINY["test"]["episodes"]
    assert (pipeline / "reports" / "timings" / "make_episode_sets.json").is_file()


@pytest.mark.parametrize("system", SYSTEMS)
def test_stage_collect_fixed_horizon(pipeline, system):
    out = pipeline / "data" / "fixed" / system
    assert not out.with_name(out.name + ".partial").exists()
    fallback = json.loads((out / "provenance.json").read_text())["config"]["mpc"][system]["fallback"]
    table = pd.read_csv(pipeline / "reports" / "fixed" / f"{system}_collection.csv")
    assert table.N.tolist() == [5, 10, 5, 10] and table.replicate.tolist() == [0, 0, 1, 1]
    assert (table.steps == TINY["collect"]["steps"]).all()
    for (N, r) in ((5, 0), (10, 0), (5, 1), (10, 1)):
        d = out / f"r{r}" / f"N{N}"
        df = pd.read_parquet(d / "transitions.parquet")
        assert len(df) == TINY["collect"]["steps"]
        summary = json.loads((d / "summary.json").read_text())
        assert summary["N"] == N and summary["steps"] == TINY["collect"]["steps"]
        assert summary["fits"] == 3  # at 100 and 200 transitions, then the final fit
        # every step says whether the fallback solver ran; none runs where there is none
        assert df.fallback_used.dtype == bool and summary["fallback_steps"] == int(df.fallback_used.sum())
        assert not (fallback == "none" and df.fallback_used.any())
        vf = QuadraticValueFunction.load(d / "value_function.json")  # validates symmetry and PSD
        nz = sum(1 for c in df.columns if c.startswith("z") and not c.startswith("z_next"))
        assert vf.nz == nz
        assert np.any(vf.theta != 0), "three fits on real data cannot leave the zero function"
        assert np.all(np.isfinite(vf(df[[f"z{i}" for i in range(nz)]].to_numpy())))


@pytest.mark.parametrize("system", SYSTEMS)
def test_stage_evaluate_fixed_horizons(pipeline, system):
    all_steps = pd.read_parquet(pipeline / "data" / "eval" / system / "fixed_steps.parquet")
    all_eps = pd.read_csv(pipeline / "reports" / "eval" / f"{system}_fixed_episodes.csv")
    # every set: horizons x (2 value-function replicates + none) x the set's episodes
    sizes = {"validation": TINY["validation"]["episodes"], "test": TINY["test"]["episodes"],
             "evaluation": TINY["evaluation"]["episodes"]}
    assert all_eps.groupby("set").size().to_dict() == {k: 2 * 3 * n for k, n in sizes.items()}
    assert set(map(tuple, all_eps[["set", "N_fixed", "replicate", "vf", "episode"]].to_numpy().tolist())) == {
        (k, N, r, r >= 0, i) for k, n in sizes.items() for N in (5, 10) for r in (0, 1, -1) for i in range(n)}
    assert len(all_steps) == all_eps.steps.sum()
    assert not (pipeline / "data" / "eval" / system / "fixed_jobs.partial").exists()
    # a value function's replicates differ (own collection seeds), so do their episode costs
    vf_rows = all_eps[all_eps.vf].set_index(["set", "N_fixed", "episode", "replicate"]).total.unstack("replicate")
    assert (vf_rows[0] != vf_rows[1]).any()
    eps = all_eps[(all_eps.set == "test") & (all_eps.replicate <= 0)]  # one value function per horizon
    steps = all_steps[(all_steps.set == "test") & (all_steps.replicate <= 0)]
    per_episode = steps.groupby(["N_fixed", "vf", "episode"]).size()
    for _, row in eps.iterrows():
        assert per_episode[(row.N_fixed, row.vf, row.episode)] == row.steps
        mine = steps[(steps.N_fixed == row.N_fixed) & (steps.vf == row.vf) & (steps.episode == row.episode)]
        assert (mine.N == row.N_fixed).all()
        assert mine.t.tolist() == list(range(row.steps))
        assert mine.cost_total.sum() == pytest.approx(row.total)
    # every policy starts from the stored initial states
    episodes = load_test_set(set_path(pipeline, system), system)
    first = steps[steps.t == 0]
    nx = len(_initial_state(episodes[0], system))
    for _, row in first.iterrows():
        np.testing.assert_array_equal(row[[f"x{i}" for i in range(nx)]].to_numpy(float),
                                      _initial_state(episodes[int(row.episode)], system))
    # one rerun recording per episode, with one mpc/N value per step
    rec = pipeline / "data" / "recordings" / system / "fixed"
    files = sorted(rec.glob("*.rrd"))
    assert len(files) == (all_eps.set == "test").sum()  # the test set's episodes only
    for _, row in eps.iterrows():
        path = rec / f"N{row.N_fixed}_{'vf_r0' if row.vf else 'novf'}_ep{row.episode:02d}.rrd"
        counts = read_entity_counts(path)
        assert counts["mpc/N"] == row.steps, path.name
        assert counts["cost/performance"] == row.steps


@pytest.mark.parametrize("stage, extra", [(test_set_stage, []),
                                          (collect_stage, ["--system", "cart_pendulum"]),
                                          (evaluate_stage, ["--system", "collision_avoidance"])])
@pytest.mark.parametrize("bad, key", [({"collect": {"stepz": 10}}, "collect.stepz"),
                                      ({"value_function": {"refit_evry": 10}}, "value_function.refit_evry"),
                                      ({"tset": {"episodes": 2}}, "tset")])
def test_wrong_key_fails_before_writing(tmp_path, stage, extra, bad, key):
    raw = merge(yaml.safe_load(PARAMS.read_text()), TINY)
    for section, values in bad.items():
        raw.setdefault(section, {}).update(values)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    root = tmp_path / "root"
    with pytest.raises(ConfigError, match=f"unknown key '{key}'"):
        stage.main(extra + ["--params", str(params), "--root", str(root)])
    assert not root.exists(), "nothing may be written for a bad params file"
