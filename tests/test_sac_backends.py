"""SAC backends (``sac.backend: sb3 | sbx``, :mod:`ahmpc.agents.sac`): the same seed gives
the same model, the saved file (safetensors, :mod:`ahmpc.artifacts`) is byte-reproducible, a
reloaded actor acts as the saved model and a restored training state equals the saved one,
loading checks backend and system with one-line errors naming the file and never runs code
from it, the config validates the new keys, and the SAC benchmark
(:mod:`ahmpc.tools.bench_sac`) reports what it measured."""

from __future__ import annotations

import copy
import dataclasses
import io
import pickle
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from ahmpc.agents.sac import (BACKENDS, ModelFileError, SACHorizon, horizon_observation_shape, load_sac, make_sac,
                              resolve_device, restore_sac, save_actor, save_sac)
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
            paths[name] = save_sac(_trained(cfg, backend, seed), d / f"{name}.safetensors")
        out[backend] = paths
    return out


@pytest.mark.parametrize("backend", BACKENDS)
def test_identical_runs_save_identical_bytes(runs, backend):
    p = runs[backend]
    assert p["a"].read_bytes() == p["b"].read_bytes()
    assert p["a"].read_bytes() != p["other_seed"].read_bytes()  # the seed does reach the model
    assert not list(p["a"].parent.glob("*.tmp"))  # written beside, then renamed


def test_plain_sb3_save_differs_between_identical_runs(cfg):
    """Why ``save_sac`` does not use SB3's own ``save``: it gives different bytes for two identical
    runs (wall-clock times in a pickle)."""
    blobs = []
    for _ in range(2):
        buf = io.BytesIO()
        _trained(cfg, "sb3", 0).save(buf)
        blobs.append(buf.getvalue())
    assert blobs[0] != blobs[1]


@pytest.mark.parametrize("backend", BACKENDS)
def test_loaded_model_acts_like_the_saved_one(cfg, runs, backend, tmp_path):
    model = _trained(cfg, backend, 0)
    path = save_sac(model, tmp_path / "model.safetensors")
    assert path.read_bytes() == runs[backend]["a"].read_bytes()  # also after other models were made
    actor = save_sac(model, tmp_path / "actor.safetensors", actor_only=True)
    assert actor.stat().st_size < path.stat().st_size / 50  # the actor alone: kilobytes
    assert save_actor(path, tmp_path / "extracted.safetensors").read_bytes() == actor.read_bytes()
    obs = np.random.default_rng(5).standard_normal((20, horizon_observation_shape(cfg, "cart_pendulum")[0]))
    obs = obs.astype(np.float32)
    want = model.predict(obs, deterministic=True)[0]
    for file in (path, actor):
        loaded = load_sac(file, backend, cfg, "cart_pendulum")
        for o in obs:
            assert SACHorizon(loaded, 50).horizon(o) == SACHorizon(model, 50).horizon(o)
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], want)


@pytest.mark.parametrize("backend", BACKENDS)
def test_restored_training_state_equals_the_saved_one(cfg, runs, backend, tmp_path):
    """Critics, targets, entropy coefficient, optimiser state and counters of a saved run put into
    a fresh model of another seed: saved again, the bytes are the original's."""
    c = _cfg(cfg, backend)
    fresh = make_sac(c, RandomRewardEnv(horizon_observation_shape(c, "cart_pendulum")[0]), 7, "cart_pendulum")
    before = save_sac(fresh, tmp_path / "fresh.safetensors").read_bytes()
    restore_sac(fresh, runs[backend]["a"])
    assert fresh.num_timesteps == STEPS and fresh._n_updates == STEPS - 50
    again = save_sac(fresh, tmp_path / "restored.safetensors").read_bytes()
    assert again == runs[backend]["a"].read_bytes() and again != before
    actor_only = save_sac(fresh, tmp_path / "actor.safetensors", actor_only=True)
    with pytest.raises(ModelFileError, match="holds the actor only"):
        restore_sac(fresh, actor_only)


def test_horizon_observation_shape_matches_the_env(cfg):
    small = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, horizon_max=3))
    shapes = {s: horizon_observation_shape(small, s) for s in SYSTEMS}
    for s in SYSTEMS:
        assert shapes[s] == make_horizon_env(small, s).observation_space.shape
    assert shapes["cart_pendulum"] != shapes["collision_avoidance"]  # so the system check below can work


def test_model_of_the_other_system_is_a_clear_error(cfg, tmp_path):
    path = save_sac(_trained(cfg, "sb3", 0, system="collision_avoidance"), tmp_path / "model.safetensors")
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


class _Planted:
    """Unpickling this writes a file: the proof that a loader ran code from the archive."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "code from the archive ran"))


@pytest.mark.parametrize("backend", BACKENDS)
def test_missing_foreign_or_pickled_file_is_refused_without_running_it(cfg, backend, tmp_path):
    """A missing file, garbage, and model archives that hold pickles (SB3's own ``model.zip``, a
    bare pickle, a torch checkpoint) are refused in one line naming the file; no code runs."""
    with pytest.raises(ModelFileError, match=f"{tmp_path / 'nope.safetensors'}: no such SAC policy file"):
        load_sac(tmp_path / "nope.safetensors", backend)
    marker = tmp_path / "ran.txt"
    sb3_zip = tmp_path / "sb3.zip"
    _trained(cfg, "sb3", 0).save(sb3_zip)
    with zipfile.ZipFile(sb3_zip, "a") as z:  # SB3's format with a planted pickle in it
        z.writestr("planted.pkl", pickle.dumps(_Planted(marker)))
    bare = tmp_path / "bare.pkl"
    bare.write_bytes(pickle.dumps(_Planted(marker)))
    torch_file = tmp_path / "checkpoint.pt"
    torch.save({"planted": _Planted(marker)}, torch_file)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all")
    for bad in (sb3_zip, bare, torch_file, garbage):
        with pytest.raises(ModelFileError) as err:
            load_sac(bad, backend, cfg, "cart_pendulum")
        msg = str(err.value)
        assert msg.startswith(f"{bad}: not a SAC policy file") and "\n" not in msg
    assert not marker.exists()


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
    from ahmpc.stages.evaluate_horizon_policy import check_models

    cfg = _cfg(cfg, "sbx")
    model = runs["sbx"]["a"]  # a cart-pendulum model
    check_models(cfg, [("cart_pendulum", model)])
    with pytest.raises(InputError) as err:
        check_models(cfg, [("cart_pendulum", model), ("collision_avoidance", model)])
    assert str(model) in str(err.value) and "run `dvc repro train_horizon_policy`" in str(err.value)
    assert "\n" not in str(err.value)
