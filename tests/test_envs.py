"""Gymnasium contract, reproducibility, episode distributions, episode ends and closed loops."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env

import ahmpc  # noqa: F401  (registers the env ids)
from ahmpc.config import config_from_dict, load_config
from ahmpc.envs import make_plant, spec_to_json
from ahmpc.envs.horizon import HorizonEnv, horizon_to_action, make_horizon_env
from ahmpc.mpc import make_mpc

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")  # gymnasium's advisory warnings


@pytest.fixture(scope="module")
def mpcs(cfg):
    return {s: make_mpc(cfg, s) for s in ("cart_pendulum", "collision_avoidance")}


def _rollout(env: HorizonEnv, seed: int, horizons) -> dict:
    obs, info = env.reset(seed=seed)
    out = {"obs": [obs], "rewards": [], "u": [], "x": [info["x"]]}
    for N in horizons:
        obs, reward, terminated, truncated, info = env.step_horizon(N)
        out["obs"].append(obs)
        out["rewards"].append(reward)
        out["u"].append(info["u"])
        out["x"].append(info["x_next"])
        if terminated or truncated:
            break
    return out


# ------------------------------------------------------------------ env checker


ENV_IDS = ["ahmpc/CartPendulum-v0", "ahmpc/CollisionAvoidance-v0", "ahmpc/CartPendulumHorizon-v0",
           "ahmpc/CollisionAvoidanceHorizon-v0"]


def _make(env_id: str, cfg, mpcs, **kwargs):
    if "Horizon" in env_id:  # share the session's MPCs: no NLP is built twice
        system = "cart_pendulum" if "CartPendulum" in env_id else "collision_avoidance"
        kwargs["mpc"] = mpcs[system]
    return gymnasium.make(env_id, cfg=cfg, **kwargs)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env_all_ids(cfg, mpcs, env_id):
    """Gymnasium's own checker; the horizon env's info holds only deterministic entries (the wall
    time lives in ``env.last_record``), so its same-seed determinism check passes too."""
    env = _make(env_id, cfg, mpcs).unwrapped
    assert isinstance(env, HorizonEnv) == ("Horizon" in env_id)
    check_env(env, skip_render_check=True)


def test_import_ahmpc_registers_the_ids_without_casadi(tmp_path):
    """``import ahmpc`` alone registers every id (string entry points: no CasADi import), from
    any working directory; ``gym.make`` then builds the env."""
    code = (
        "import sys, gymnasium, ahmpc\n"
        f"ids = {ENV_IDS!r}\n"
        "missing = [i for i in ids if i not in gymnasium.registry]\n"
        "assert not missing, missing\n"
        "assert 'casadi' not in sys.modules, 'registration imported casadi'\n"
        "from ahmpc.config import load_config\n"
        f"env = gymnasium.make('ahmpc/CollisionAvoidance-v0', cfg=load_config({str(PARAMS)!r}))\n"
        "obs, info = env.reset(seed=0)\n"
        "assert env.observation_space.contains(obs)\n"
        "print('ok')\n"
    )
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_unknown_render_mode_is_an_error(cfg, mpcs, env_id):
    with pytest.raises(ValueError, match="render_mode 'human' is not supported"):
        _make(env_id, cfg, mpcs, render_mode="human")
    env = _make(env_id, cfg, mpcs, render_mode="rgb_array").unwrapped
    assert env.render_mode == "rgb_array" and env.metadata["render_modes"] == ["rgb_array"]


def test_reset_info_leaves_episode_to_record_episode_statistics(cfg):
    """``info["episode"]`` belongs to RecordEpisodeStatistics: reset must not write it."""
    env = gymnasium.wrappers.RecordEpisodeStatistics(make_plant(cfg, "cart_pendulum"))
    _, info = env.reset(seed=0)
    assert "episode" not in info
    rewards = []
    for _ in range(cfg.cart_pendulum.max_steps):
        _, r, terminated, truncated, info = env.step(env.action_space.high)  # full force: the pole falls
        rewards.append(r)
        if terminated or truncated:
            break
    assert terminated and info["episode"]["l"] == len(rewards)
    assert info["episode"]["r"] == pytest.approx(sum(rewards))


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_horizon_env_vectorises_with_different_horizons(cfg, mpcs, system):
    """SyncVectorEnv stacks info entries: they must not change shape with N (P_stage is on the env)."""
    envs = gymnasium.vector.SyncVectorEnv([lambda: make_horizon_env(cfg, system, mpc=mpcs[system])] * 2)
    envs.reset(seed=[1, 1])
    H = cfg.mpc.horizon_max
    actions = np.array([[horizon_to_action(2, H)], [horizon_to_action(7, H)]], dtype=np.float32)
    for _ in range(3):
        obs, rewards, terminated, truncated, info = envs.step(actions)
    assert obs.shape == (2, envs.single_observation_space.shape[0])
    np.testing.assert_array_equal(info["N"], [2, 7])
    assert info["x"].shape == (2, make_plant(cfg, system).model.nx)
    shapes = [e.P_stage.shape[0] for e in envs.envs]
    assert shapes == [3, 8]  # N + 1 rows each, kept off info
    assert "P_stage" not in info
    envs.close()


# -------------------------------------------------------------- reproducibility


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_same_seed_same_episode_bit_for_bit(cfg, mpcs, system):
    """Two envs, one with a freshly built MPC: the same seed gives the same closed loop exactly."""
    horizons = [10, 5, 20, 10, 3]
    a = _rollout(make_horizon_env(cfg, system, mpc=mpcs[system]), 42, horizons)
    b = _rollout(make_horizon_env(cfg, system, mpc=make_mpc(cfg, system)), 42, horizons)
    assert len(a["rewards"]) == len(horizons)
    for key in a:
        assert len(a[key]) == len(b[key])
        for va, vb in zip(a[key], b[key]):
            np.testing.assert_array_equal(va, vb, err_msg=key)
    c = _rollout(make_horizon_env(cfg, system, mpc=mpcs[system]), 43, horizons[:1])
    assert not np.array_equal(a["obs"][1], c["obs"][1]), "another seed should give another episode"


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_stored_episode_spec_reproduces_the_episode(cfg, system):
    env = make_plant(cfg, system)
    obs, info = env.reset(seed=7)
    stored = json.loads(json.dumps(spec_to_json(env.episode)))  # through a JSON file's format
    params = env.stage_parameters(0, 51)
    other = make_plant(cfg, system)
    other.reset(seed=999)  # a different state first: the spec must overwrite everything
    obs2, info2 = other.reset(options={"episode": stored})
    np.testing.assert_array_equal(obs, obs2)
    np.testing.assert_array_equal(env.x, other.x)
    np.testing.assert_array_equal(params, other.stage_parameters(0, 51))
    assert env.episode.keys() == other.episode.keys()
    for k, v in env.episode.items():
        np.testing.assert_array_equal(v, other.episode[k], err_msg=k)
    # and the plant steps identically
    u = (env.action_space.low + env.action_space.high) / 2
    np.testing.assert_array_equal(env.step(u)[0], other.step(u)[0])


def test_unknown_reset_option_is_an_error(cfg):
    with pytest.raises(ValueError, match="unknown reset option"):
        make_plant(cfg, "cart_pendulum").reset(options={"epsiode": {}})


# ------------------------------------------------------ episode distributions


def test_cart_pendulum_episode_distribution(cfg):
    env = make_plant(cfg, "cart_pendulum")
    c = cfg.cart_pendulum
    rng = np.random.default_rng(0)
    half = np.array([c.init_eta, c.init_v, c.init_beta, c.init_omega])
    for _ in range(200):
        ep = env.sample_episode(rng)
        assert np.all(np.abs(ep["x0"]) <= half)
        assert ep["references"].shape == (-(-c.max_steps // c.reference_period),)
        assert np.all((ep["references"] >= c.reference_low) & (ep["references"] <= c.reference_high))
    env.reset(options={"episode": {"x0": np.zeros(4), "references": [0.1, 0.2, 0.3]}})
    refs = env.stage_parameters(0, c.max_steps + 10).ravel()
    assert refs[c.reference_period - 1] == 0.1 and refs[c.reference_period] == 0.2
    assert np.all(refs[2 * c.reference_period:] == 0.3)  # the last value holds beyond the episode


def test_collision_avoidance_obstacles_clear_of_start_and_goal(cfg):
    """Radius U(r_min, r_max); centre = a path point farther than clearance * r from start and
    goal plus an offset of at most r, so the start and the goal lie outside every obstacle."""
    c = cfg.collision_avoidance
    env = make_plant(cfg, "collision_avoidance")
    rng = np.random.default_rng(1)
    for _ in range(200):
        ep = env.sample_episode(rng)
        env.reset(options={"episode": ep})
        assert abs(np.rad2deg(ep["heading"])) <= c.ref_heading_max_deg
        assert c.ref_length_min <= ep["length"] <= c.ref_length_max
        path, goal = env.path, env.goal
        assert np.allclose(np.linalg.norm(np.diff(path, axis=0), axis=1), c.ref_step)
        for o in ep["obstacles"]:
            centre, r = o[:2], o[2]
            assert c.obstacle_radius_min <= r <= c.obstacle_radius_max
            eligible = (np.linalg.norm(path, axis=1) > c.obstacle_clearance * r) & (
                np.linalg.norm(path - goal, axis=1) > c.obstacle_clearance * r)
            assert np.min(np.linalg.norm(path[eligible] - centre, axis=1)) <= r + 1e-12
            assert np.linalg.norm(centre) > (c.obstacle_clearance - 1) * r
            assert np.linalg.norm(centre - goal) > (c.obstacle_clearance - 1) * r
        b = np.abs(ep["bias"])
        assert b.shape == (c.max_steps, c.n_obstacles, 3)
        assert np.all((b[..., :2] >= c.bias_xy_min) & (b[..., :2] <= c.bias_xy_max))
        assert np.all((b[..., 2] >= c.bias_r_min) & (b[..., 2] <= c.bias_r_max))
        assert np.all(ep["bias"] == ep["bias"][0])  # bias_mode: episode
        assert not env.events(np.zeros(3))[0]  # the start is collision free


def test_projected_obstacles_exact_now_and_worse_further_ahead(cfg):
    c = cfg.collision_avoidance
    env = make_plant(cfg, "collision_avoidance")
    env.reset(seed=4)
    K = cfg.mpc.horizon_max
    true = env.obstacles
    proj = env.projected_obstacles(K)
    assert proj.shape == (K, c.n_obstacles, 3)
    np.testing.assert_array_equal(proj[0], true)
    err = np.linalg.norm(proj - true[None], axis=2)  # (K, n)
    assert np.all(np.diff(err, axis=0) > 0), "error must grow strictly with the prediction step"
    # the formula: true + b * min(d / scale, 1) * k / (N_max - 1)
    d = np.linalg.norm(true[:, :2] - env.x[:2], axis=1)
    growth = np.minimum(d / c.bias_distance_scale, 1.0)
    k = np.arange(K)[:, None, None] / (K - 1)
    np.testing.assert_allclose(proj, true[None] + k * (env.bias[0] * growth[:, None])[None], rtol=1e-12)
    # the error also grows with the distance to the obstacle (below the saturation distance)
    o = true[0, :2]
    near = env.projected_obstacles(K, pos=o - np.array([2.0, 0.0]))
    far = env.projected_obstacles(K, pos=o - np.array([6.0, 0.0]))
    assert np.linalg.norm(far[-1, 0] - true[0]) > np.linalg.norm(near[-1, 0] - true[0])
    # the MPC sees exactly these projections
    P = env.mpc_parameters(10)
    np.testing.assert_array_equal(P[:, 4:].reshape(11, c.n_obstacles, 3), env.projected_obstacles(11))


def test_bias_redrawn_every_step_option(cfg):
    with PARAMS.open() as fh:
        raw = yaml.safe_load(fh)
    raw = copy.deepcopy(raw)
    raw["collision_avoidance"]["bias_mode"] = "step"
    env = make_plant(config_from_dict(raw), "collision_avoidance")
    env.reset(seed=0)
    assert not np.allclose(env.bias[0], env.bias[1])
    p0 = env.projected_obstacles(10)
    env.step(np.zeros(2, dtype=np.float32))  # stand still: only the bias draw changes
    assert not np.allclose(env.projected_obstacles(10)[1:], p0[1:])


# ------------------------------------------------------------------ episode ends


def _ca_episode(env, rng_seed=0, heading=0.0, length=60, obstacles=None):
    ep = env.sample_episode(np.random.default_rng(rng_seed))
    ep["heading"], ep["length"] = heading, length
    if obstacles is not None:
        ep["obstacles"] = np.asarray(obstacles, dtype=float)
    return ep


def test_collision_with_true_obstacle_terminates(cfg):
    env = make_plant(cfg, "collision_avoidance")
    far = [[0.0, 50.0, 0.5], [0.0, -50.0, 0.5]]
    env.reset(options={"episode": _ca_episode(env, obstacles=[[4.0, 0.0, 0.8], *far])})
    for t in range(30):
        _, reward, terminated, truncated, info = env.step(np.array([5.0, 0.0], dtype=np.float32))
        if terminated:
            break
    assert terminated and not truncated
    assert info["violation"] and not info["goal_reached"]
    assert np.linalg.norm(info["x_next"][:2] - [4.0, 0.0]) <= 0.8
    assert np.linalg.norm(info["x"][:2] - [4.0, 0.0]) > 0.8  # the step before was clear
    assert t == 6  # 3.2 m at 0.5 m per step


def test_clearance_in_info_describes_the_state_the_episode_end_is_judged_on(cfg):
    env = make_plant(cfg, "collision_avoidance")
    far = [[0.0, 50.0, 0.5], [0.0, -50.0, 0.5]]
    env.reset(options={"episode": _ca_episode(env, obstacles=[[4.0, 0.0, 0.8], *far])})
    terminated = False
    while not terminated:
        _, _, terminated, _, info = env.step(np.array([5.0, 0.0], dtype=np.float32))
    assert info["violation"]
    assert info["clearance"] <= 0


def test_reaching_the_goal_terminates(cfg):
    c = cfg.collision_avoidance
    env = make_plant(cfg, "collision_avoidance")
    far = [[0.0, 50.0, 0.5], [0.0, -50.0, 0.5], [-50.0, 0.0, 0.5]]
    env.reset(options={"episode": _ca_episode(env, length=60, obstacles=far)})
    for _ in range(c.max_steps):
        _, _, terminated, truncated, info = env.step(np.array([5.0, 0.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["goal_reached"] and not info["violation"]
    assert np.linalg.norm(info["x_next"][:2] - env.goal) <= c.goal_tolerance
    assert np.linalg.norm(info["x"][:2] - env.goal) > c.goal_tolerance


@pytest.mark.parametrize("x0, u, index", [
    ([1.40, 1.0, 0.0, 0.0], 5.0, 0),  # the cart runs off the track
    ([0.0, 0.0, 1.45, 1.0], 0.0, 2),  # the pole falls past 90 degrees
])
def test_cart_pendulum_leaving_the_state_box_terminates(cfg, x0, u, index):
    c = cfg.cart_pendulum
    bound = {0: c.eta_max, 2: c.beta_max}[index]
    env = make_plant(cfg, "cart_pendulum")
    env.reset(options={"episode": {"x0": x0, "references": [0.0]}})
    for _ in range(c.max_steps):
        _, _, terminated, truncated, info = env.step(np.array([u], dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated and info["violation"]
    assert abs(info["x_next"][index]) > bound and abs(info["x"][index]) <= bound


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_time_out_truncates_at_max_steps(cfg, system):
    """At rest with zero input nothing happens until the time limit."""
    env = make_plant(cfg, system)
    if system == "cart_pendulum":
        env.reset(options={"episode": {"x0": np.zeros(4), "references": [0.0]}})
    else:
        env.reset(options={"episode": _ca_episode(env, obstacles=[[0, 50, .5], [0, -50, .5], [-50, 0, .5]])})
    u = np.zeros(env.model.nu, dtype=np.float32)
    for t in range(1, env.max_steps + 1):
        _, _, terminated, truncated, _ = env.step(u)
        assert not terminated
        assert truncated == (t == env.max_steps)
    assert env.t == env.max_steps


# ------------------------------------------------------------------ closed loops


def test_cart_pendulum_closed_loop_tracks_switching_reference(cfg, mpcs):
    env = make_horizon_env(cfg, "cart_pendulum", mpc=mpcs["cart_pendulum"])
    env.reset(seed=1)
    refs = env.plant.episode["references"]
    assert len(refs) == 3 and np.max(np.abs(np.diff(refs))) > 0.5  # a real switch
    steps = 0
    while True:
        _, reward, terminated, truncated, info = env.step_horizon(30)
        steps += 1
        assert not info["violation"] and info["success"]
        assert info["cost_constraint"] == 0
        if terminated or truncated:
            break
    assert steps == cfg.cart_pendulum.max_steps and truncated and not terminated
    eta, v, beta, _ = env.plant.x
    assert abs(eta - refs[-1]) < 0.1 and abs(v) < 0.5 and abs(beta) < 0.2


def test_collision_avoidance_closed_loop_reaches_goal(cfg, mpcs):
    env = make_horizon_env(cfg, "collision_avoidance", mpc=mpcs["collision_avoidance"])
    env.reset(seed=5)
    p = env.plant
    # non-trivial: the straight reference runs through an obstacle
    path_clearance = np.linalg.norm(p.path[:, None] - p.obstacles[None, :, :2], axis=2) - p.obstacles[None, :, 2]
    assert path_clearance.min() < -0.3
    while True:
        _, reward, terminated, truncated, info = env.step_horizon(10)
        assert info["clearance"] > 0 and not info["violation"]
        if terminated or truncated:
            break
    assert terminated and info["goal_reached"]
    traj = np.array(p.trajectory)
    clearance = np.linalg.norm(traj[:, None, :2] - p.obstacles[None, :, :2], axis=2) - p.obstacles[None, :, 2]
    assert clearance.min() > 0


def test_horizon_action_mapping_in_the_env(cfg, mpcs):
    env = make_horizon_env(cfg, "cart_pendulum", mpc=mpcs["cart_pendulum"])
    env.reset(seed=0)
    for a, N in ((-1.0, 1), (0.0, 26), (1.0, cfg.mpc.horizon_max)):
        _, reward, _, _, info = env.step(np.array([a], dtype=np.float32))
        assert info["N"] == N
        assert reward == pytest.approx(-cfg.horizon_policy.cart_pendulum.reward_scale * info["cost_total"])
    with pytest.raises(ValueError, match=r"horizon N must be an integer in \[1, 50\]"):
        env.step_horizon(0)


def test_episode_drawn_with_other_parameters_is_a_clear_error(cfg):
    """A stored collision-avoidance episode must match max_steps / n_obstacles of the config."""
    import dataclasses

    plant = make_plant(cfg, "collision_avoidance")
    plant.reset(seed=0)
    spec = spec_to_json(plant.episode)
    shorter = make_plant(dataclasses.replace(cfg, collision_avoidance=dataclasses.replace(
        cfg.collision_avoidance, max_steps=cfg.collision_avoidance.max_steps - 1)), "collision_avoidance")
    with pytest.raises(ValueError, match="episode 'bias' has shape .* drawn with other parameters"):
        shorter.reset(options={"episode": spec})
