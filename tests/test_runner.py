"""The one closed loop (ahmpc.rollout.runner): budgets, episode starts, terminal cost, frames."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ahmpc.agents import FixedHorizon
from ahmpc.envs import make_plant
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.mpc import make_mpc
from ahmpc.rollout.runner import RandomHorizon, closed_loop
from ahmpc.value_function import QuadraticValueFunction, ValueFunctionLearner

MAX_STEPS = 5


@pytest.fixture(scope="module")
def short(cfg):
    """Cart-pendulum episodes of 5 steps (time-outs), so budgets cut and restart episodes."""
    return replace(cfg, cart_pendulum=replace(cfg.cart_pendulum, max_steps=MAX_STEPS))


@pytest.fixture(scope="module")
def env(short):
    return make_horizon_env(short, "cart_pendulum", mpc=make_mpc(short, "cart_pendulum"))


def test_step_budget_from_seeds_restarts_episodes_in_seed_order(short, env):
    seeds = [11, 12, 13, 14]
    steps = list(closed_loop(env, FixedHorizon(3), seeds=seeds, steps=12))
    assert len(steps) == 12
    assert [s.episode for s in steps] == [0] * 5 + [1] * 5 + [2] * 2  # the third episode is cut by the budget
    assert [s.k for s in steps] == [0, 1, 2, 3, 4] * 2 + [0, 1]
    assert [s.done for s in steps] == ([False] * 4 + [True]) * 2 + [False, False]
    plant = make_plant(short, "cart_pendulum")
    for i in range(3):  # each episode starts where a reset with its seed starts
        _, info = plant.reset(seed=seeds[i])
        first = next(s for s in steps if s.episode == i)
        np.testing.assert_array_equal(first.info["x"], info["x"])
    assert all(s.N == 3 and s.record.N == 3 for s in steps)


def test_stored_episodes_run_to_their_end_with_frames(short, env):
    plant = make_plant(short, "cart_pendulum")
    specs = []
    for seed in (1, 2):
        plant.reset(seed=seed)
        specs.append(dict(plant.episode))
    steps = list(closed_loop(env, FixedHorizon(4), episodes=specs, frames=True))
    assert len(steps) == 2 * MAX_STEPS and steps[-1].truncated
    np.testing.assert_array_equal(steps[0].info["x"], specs[0]["x0"])
    np.testing.assert_array_equal(steps[MAX_STEPS].info["x"], specs[1]["x0"])
    frame = steps[0].frame
    assert frame["N"] == 4 and frame["solve_time_s"] == steps[0].record.solve_time_s
    assert frame["drawing"].series["plant/reference/eta_r"] == specs[0]["references"][0]
    assert all(s.frame is None for s in closed_loop(env, FixedHorizon(4), episodes=specs[:1]))


def test_terminal_cost_is_set_once_for_the_run(short, env):
    vf = QuadraticValueFunction(P=np.eye(5), q=np.zeros(5), c=0.0)
    list(closed_loop(env, FixedHorizon(2), seeds=[0], steps=1, terminal_cost=vf))
    assert env.terminal_cost is vf
    learner = ValueFunctionLearner(5, short.value_function, short.mpc.gamma)
    list(closed_loop(env, FixedHorizon(2), seeds=[0, 1], steps=7, terminal_cost=learner))
    assert len(learner) == 7  # every step of the run is a transition
    list(closed_loop(env, FixedHorizon(2), seeds=[0], steps=1))  # KEEP: left as it is
    assert env.terminal_cost is learner
    env.terminal_cost = None


def test_random_horizons_draw_once_per_step_from_the_generator(env):
    a = [s.N for s in closed_loop(env, RandomHorizon(np.random.default_rng(5), 6), seeds=[3], steps=4)]
    b = np.random.default_rng(5).integers(1, 7, size=4).tolist()
    assert a == b


def test_bad_arguments(env):
    with pytest.raises(ValueError, match="exactly one of episodes"):
        list(closed_loop(env, FixedHorizon(2)))
    with pytest.raises(ValueError, match="exactly one of episodes"):
        list(closed_loop(env, FixedHorizon(2), episodes=[], seeds=[1]))
    with pytest.raises(ValueError, match="steps must be >= 0"):
        list(closed_loop(env, FixedHorizon(2), seeds=[1], steps=-1))
