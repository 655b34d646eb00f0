"""Episode recordings: write synthetic 7-step episodes, read them back."""

from __future__ import annotations

import numpy as np
import pytest

from ahmpc.logging.rerun import read_entity_counts, read_static_entities, record_episode

T = 7


def _common(rng: np.random.Generator, t: int, nx: int, nu: int, n: int) -> dict:
    return {
        "t": t,
        "x": rng.normal(size=nx),
        "u": rng.normal(size=nu),
        "N": n,
        "x_pred": rng.normal(size=(n + 1, nx)),
        "stage_cost": float(rng.random()),
        "cost_performance": float(rng.random()),
        "cost_computation": 0.01 * n,
        "cost_constraint": 0.0,
        "solve_time_s": 1e-3 * (1 + n),
        "success": t != 3,
        "unknown_key": "ignored",
    }


def _cart_pendulum_steps() -> tuple[list[dict], dict]:
    rng = np.random.default_rng(0)
    steps = []
    for t in range(T):
        n = 1 + 3 * t  # horizon changes over the episode
        step = _common(rng, t, 4, 1, n)
        step["reference"] = 0.3
        if t % 2 == 0:  # optional key
            step["reference_pred"] = np.full(n + 1, 0.3)
        steps.append(step)
    return steps, {"references": [0.3, -0.5, 0.8], "something_else": 1}


def _collision_avoidance_steps() -> tuple[list[dict], dict]:
    rng = np.random.default_rng(1)
    obstacles = np.array([[3.0, 0.5, 0.7], [6.0, -0.4, 0.5], [9.0, 1.0, 0.9]])
    reference = np.c_[np.linspace(0, 12, 41), np.linspace(0, 2, 41)]
    steps = []
    for t in range(T):
        n = 2 + t
        step = _common(rng, t, 3, 2, n)
        step["projected_obstacles"] = obstacles[None] + 0.1 * rng.normal(size=(n + 1, 3, 3))
        step["reference_point"] = reference[t]
        steps.append(step)
    return steps, {"obstacles": obstacles, "reference": reference, "goal": reference[-1]}


def test_cart_pendulum_recording(tmp_path):
    steps, episode = _cart_pendulum_steps()
    out = record_episode(tmp_path / "sub" / "cp.rrd", "cart_pendulum", steps, episode, title="cart test")
    assert out == tmp_path / "sub" / "cp.rrd" and out.is_file()
    assert [p.name for p in out.parent.iterdir()] == ["cp.rrd"]  # no temporary file left

    counts = read_entity_counts(out)
    per_step = [
        "plant/state/eta", "plant/state/v", "plant/state/beta", "plant/state/omega",
        "plant/input/force", "plant/reference/eta_r",
        "mpc/N", "mpc/solve_time_ms", "mpc/success",
        "cost/stage", "cost/performance", "cost/computation", "cost/constraint",
        "mpc/prediction/eta", "mpc/prediction/beta",
        "world/cart", "world/pole", "world/prediction/pole_tip",
    ]
    for entity in per_step:
        assert counts.get(entity) == T, (entity, counts.get(entity))
    assert counts["mpc/prediction/eta_r"] == 4  # only logged where reference_pred was given
    assert {"title", "world/track"} <= read_static_entities(out)
    assert counts["title"] == 0
    assert not any(e.startswith("__") for e in counts)


def test_collision_avoidance_recording(tmp_path):
    steps, episode = _collision_avoidance_steps()
    out = record_episode(tmp_path / "ca.rrd", "collision_avoidance", steps, episode, title="ca test")
    counts = read_entity_counts(out)
    per_step = [
        "plant/state/px", "plant/state/py", "plant/state/theta",
        "plant/input/speed", "plant/input/turn_rate",
        "mpc/N", "mpc/solve_time_ms", "cost/stage", "cost/constraint",
        "world/prediction", "world/vehicle", "world/vehicle/heading", "world/trail",
        "world/reference_point", "world/obstacles/projected", "world/obstacles/projection_drift",
    ]
    for entity in per_step:
        assert counts.get(entity) == T, (entity, counts.get(entity))
    static = read_static_entities(out)
    assert {"title", "world/obstacles/true", "world/reference_path", "world/goal"} <= static
    for entity in ("world/obstacles/true", "world/reference_path", "world/goal"):
        assert counts[entity] == 0


def test_two_recordings_in_one_process_are_independent(tmp_path):
    cp_steps, cp_episode = _cart_pendulum_steps()
    ca_steps, ca_episode = _collision_avoidance_steps()
    a = record_episode(tmp_path / "a.rrd", "cart_pendulum", cp_steps[:3], cp_episode)
    b = record_episode(tmp_path / "b.rrd", "collision_avoidance", ca_steps, ca_episode)
    ca, cb = read_entity_counts(a), read_entity_counts(b)
    assert ca["mpc/N"] == 3 and cb["mpc/N"] == T
    assert "world/obstacles/true" not in ca and "world/pole" not in cb


def test_failed_solve_without_prediction_and_unknown_system(tmp_path):
    steps, episode = _collision_avoidance_steps()
    steps[2]["x_pred"] = np.full_like(steps[2]["x_pred"], np.nan)  # failed solve: no plan drawn
    del steps[4]["projected_obstacles"]
    counts = read_entity_counts(record_episode(tmp_path / "f.rrd", "collision_avoidance", steps, episode))
    assert counts["world/prediction"] == T - 1
    assert counts["world/obstacles/projected"] == T - 1
    assert counts["mpc/N"] == T
    with pytest.raises(ValueError):
        record_episode(tmp_path / "x.rrd", "quadrotor", steps, episode)
    assert not (tmp_path / "x.rrd").exists()
