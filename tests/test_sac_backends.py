"""SAC backends (``sac.backend: sb3 | sbx``, :mod:`ahmpc.agents.sac`): the same seed gives
the same model, ``model.zip`` is byte-reproducible, loading checks backend and system with
one-line errors naming the file, the config validates the new keys, and the SAC benchmark
(:mod:`ahmpc.tools.bench_sac`) reports what it measured."""

from __future__ import annotations

import copy
import dataclasses
import io
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from ahmpc.agents.sac import (BACKENDS, ModelFileError, SACHorizon, horizon_observation_shape, load_sac, make_sac,
                              resolve_device, save_sac)
from ahmpc.config import SYSTEMS, ConfigError, config_from_dict
from ahmpc.envs.horizon import make_horizon_env

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"

STEPS = 120  # 70 gradient steps after learning_starts=50


class RandomRewardEnv(gym.Env):
    """Episodes of 10 steps, observations and rewards drawn from the env's seeded RNG: the
    run depends on SAC's seed only. ``obs_dim`` lets it stand in for either system."""

    def __init__(self, obs_dim: int):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.k = 0

    def _obs(self):
        return self.np_random.standard_normal(self.observation_space.shape).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        return self._obs(), {}

    def step(self, action):
        self.k += 1
        return self._obs(), -float(np.square(action).sum()), False, self.k >= 10, {}


def _cfg(cfg, backend: str):
    return dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, backend=backend, learning_starts=50,
                                                            buffer_size=1000))


def _trained(cfg, backend: str, seed: int, system: str = "cart_pendulum"):
    torch.set_num_threads(1)
    c = _cfg(cfg, backend)
    model = make_sac(c, RandomRewardEnv(horizon_observation_shape(c, system)[0]), seed, system)
    model.learn(total_timesteps=STEPS)
    return model


@pytest.fixture(scope="module")
def runs(cfg, tmp_path_factory):
    """Per backend: two identical runs (seed 0) and one with seed 1, saved by ``save_sac``."""
    out = {}
    for backend in BACKENDS:
        d = tmp_path_factory.mktemp(f"runs_{backend}")
        paths = {}
        for name, seed in (("a", 0), ("b", 0), ("other_seed", 1)):
            paths[name] = save_sac(_trained(cfg, backend, seed), d / f"{name}.zip")
        out[backend] = paths
    return out


@pytest.mark.parametrize("backend", BACKENDS)
def test_identical_runs_save_identical_bytes(runs, backend):
    p = runs[backend]
    assert p["a"].read_bytes() == p["b"].read_bytes()
    assert p["a"].read_bytes() != p["other_seed"].read_bytes()  # the seed does reach the model
    with zipfile.ZipFile(p["a"]) as z:
        assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)}
        assert "system_info.txt" not in z.namelist()
    assert not list(p["a"].parent.glob("*.tmp"))  # written beside, then renamed


def test_plain_sb3_save_differs_between_identical_runs(cfg):
    """What ``save_sac`` fixes: SB3's own ``save`` of two identical runs gives different bytes."""
    blobs = []
    for _ in range(2):
        buf = io.BytesIO()
        _trained(cfg, "sb3", 0).save(buf)
        blobs.append(buf.getvalue())
    assert blobs[0] != blobs[1]


@pytest.mark.parametrize("backend", BACKENDS)
def test_loaded_model_acts_like_the_saved_one(cfg, runs, backend, tmp_path):
    model = _trained(cfg, backend, 0)
    path = save_sac(model, tmp_path / "model.zip")
    assert path.read_bytes() == runs[backend]["a"].read_bytes()  # also across processes' state
    loaded = load_sac(path, backend, cfg, "cart_pendulum")
    assert loaded.num_timesteps == STEPS and loaded._n_updates == STEPS - 50
    obs = np.random.default_rng(5).standard_normal((20, horizon_observation_shape(cfg, "cart_pendulum")[0]))
    obs = obs.astype(np.float32)
    for o in obs:
        assert SACHorizon(loaded, 50).horizon(o) == SACHorizon(model, 50).horizon(o)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_horizon_observation_shape_matches_the_env(cfg):
    small = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, horizon_max=3))
    shapes = {s: horizon_observation_shape(small, s) for s in SYSTEMS}
    for s in SYSTEMS:
        assert shapes[s] == make_horizon_env(small, s).observation_space.shape
    assert shapes["cart_pendulum"] != shapes["collision_avoidance"]  # so the system check below can work


def test_model_of_the_other_system_is_a_clear_error(cfg, tmp_path):
    path = save_sac(_trained(cfg, "sb3", 0, system="collision_avoidance"), tmp_path / "model.zip")
    load_sac(path, "sb3", cfg, "collision_avoidance")  # its own system loads
    with pytest.raises(ModelFileError) as e:
        load_sac(path, "sb3", cfg, "cart_pendulum")
    msg = str(e.value)
    assert str(path) in msg and "cart_pendulum" in msg and "another system" in msg and "\n" not in msg


def test_model_of_the_other_backend_is_a_clear_error(runs):
    for saved, other in (("sb3", "sbx"), ("sbx", "sb3")):
        path = runs[saved]["a"]
        with pytest.raises(ModelFileError, match=f"{path}: saved by the {saved} backend, but sac.backend is {other}"):
            load_sac(path, other)


def test_missing_or_foreign_file_is_a_clear_error(tmp_path):
    with pytest.raises(ModelFileError, match=f"{tmp_path / 'nope.zip'}: no such model file"):
        load_sac(tmp_path / "nope.zip", "sb3")
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ModelFileError, match=f"{bad}: not a SAC model.zip"):
        load_sac(bad, "sb3")


def _params() -> dict:
    return yaml.safe_load(PARAMS.read_text())


@pytest.mark.parametrize("key, value", [("backend", "jax"), ("device", "gpu"), ("backend", None)])
def test_config_rejects_bad_backend_and_device(key, value):
    data = copy.deepcopy(_params())
    data["sac"][key] = value
    with pytest.raises(ConfigError, match=f"'sac.{key}' must be one of"):
        config_from_dict(data)


def test_config_requires_backend_and_device():
    data = copy.deepcopy(_params())
    del data["sac"]["device"]
    with pytest.raises(ConfigError, match="sac.device"):
        config_from_dict(data)
    cfg = config_from_dict(_params())
    assert cfg.sac.backend in BACKENDS and cfg.sac.device in ("auto", "cpu", "cuda")


@pytest.mark.parametrize("backend", BACKENDS)
def test_device_resolution_on_cpu(backend):
    if backend == "sb3":
        has_gpu = torch.cuda.is_available()
    else:
        import jax

        has_gpu = any(d.platform == "gpu" for d in jax.devices())
    assert resolve_device(backend, "cpu") == "cpu"
    assert resolve_device(backend, "auto") == ("cuda" if has_gpu else "cpu")
    if not has_gpu:
        with pytest.raises(ValueError, match=f"sac.device is cuda but {backend} sees no GPU"):
            resolve_device(backend, "cuda")
    resolve_device(backend, "cpu")  # leave JAX on the CPU for the other tests


def test_bench_sac_times_every_candidate_at_the_study_settings(cfg):
    from ahmpc.tools.bench_sac import build, run

    res = run(cfg, systems=("cart_pendulum",), candidates=("sb3", "sb3_fused_adam"), fill=300, rounds=2,
              steps_per_round=2, progress=False)
    assert not res["errors"]
    rows = {(r["candidate"], r["what"]): r for r in res["rows"]}
    assert set(rows) == {(c, w) for c in ("sb3", "sb3_fused_adam") for w in ("train", "predict")}
    for r in rows.values():
        assert r["n"] == 4 and r["p10_ms"] <= r["median_ms"] <= r["p90_ms"]
    assert rows["sb3", "train"]["ratio_to_sb3"] == 1.0
    assert res["settings"]["batch_size"] == cfg.sac.batch_size
    # the candidates are the study's SAC: same networks, same hyperparameters as make_sac builds
    m = build(cfg, "collision_avoidance", "sb3", 300)
    assert m.replay_buffer.size() == 300 and m.batch_size == cfg.sac.batch_size and m.tau == cfg.sac.tau
    assert m.observation_space.shape == horizon_observation_shape(cfg, "collision_avoidance")
    sizes = [layer.out_features for layer in m.policy.actor.latent_pi if isinstance(layer, torch.nn.Linear)]
    assert sizes == list(cfg.sac.policy_layers)
    critic = [layer.out_features for layer in m.policy.critic.q_networks[0] if isinstance(layer, torch.nn.Linear)]
    assert critic == [*cfg.sac.critic_layers, 1] and len(m.policy.critic.q_networks) == 2


def test_check_models_names_the_model_of_the_wrong_system(cfg, runs):
    """``check_models`` accepts a model of the system it is checked for and refuses one of the
    other system with the one-line input error: the file and the stage that remakes it."""
    from ahmpc.runtime.cli import InputError
    from ahmpc.stages.inputs import check_models

    cfg = _cfg(cfg, "sbx")
    model = runs["sbx"]["a"]  # a cart-pendulum model
    check_models(cfg, [("cart_pendulum", model)])
    with pytest.raises(InputError) as err:
        check_models(cfg, [("cart_pendulum", model), ("collision_avoidance", model)])
    assert str(model) in str(err.value) and "run `dvc repro train_horizon_policy`" in str(err.value)
    assert "\n" not in str(err.value)
