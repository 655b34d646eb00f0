"""Rollout policy improvement (ahmpc.agents.headroom): exact state copies, never worse than its base."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ahmpc.agents import FixedHorizon
from ahmpc.agents.headroom import RolloutImprovement, restore, snapshot
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.rollout.evaluate import run_episode
from ahmpc.value_function import ValueFunctionLearner

pytestmark = pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")  # gymnasium's advisory warnings

STEPS = {"cart_pendulum": 30, "collision_avoidance": 25}


def _env(cfg, system):
    env = make_horizon_env(cfg, system)
    env.plant.max_steps = STEPS[system]  # short episodes: the rollout simulates T^2 / 2 steps per candidate
    return env


def _episode(env, seed):
    return env.plant.sample_episode(np.random.default_rng(seed))


def _totals(rows):
    return pd.DataFrame(rows).cost_total.to_numpy()


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_a_restored_state_repeats_the_closed_loop_exactly(cfg, system):
    env = _env(cfg, system)
    env.reset(options={"episode": _episode(env, 3)})
    for _ in range(4):
        env.step_horizon(4)
    state = snapshot(env)
    first = [env.step_horizon(N)[4]["cost_total"] for N in (2, 7, 3)]
    x_after = env.plant.x.copy()
    restore(env, state)
    assert env.plant.t == 4 and len(env.plant.trajectory) == 5
    np.testing.assert_array_equal(env.plant.x, state.x)
    again = [env.step_horizon(N)[4]["cost_total"] for N in (2, 7, 3)]
    assert again == first
    np.testing.assert_array_equal(env.plant.x, x_after)


@pytest.mark.parametrize("system,base,hold", [("cart_pendulum", 3, 1), ("cart_pendulum", 3, 4),
                                               ("collision_avoidance", 4, 3)])
def test_rollout_is_never_worse_than_its_base_and_its_choice_differs_somewhere(cfg, system, base, hold):
    env = _env(cfg, system)
    gains, differs = [], False
    for seed in (0, 1):
        episode = _episode(env, seed)
        base_rows, base_ep, _ = run_episode(env, FixedHorizon(base), episode)
        policy = RolloutImprovement(env, base, (2, base, 8), hold=hold)
        rows, ep, _ = run_episode(env, policy, episode)
        assert ep["total"] <= base_ep["total"] + 1e-9
        gains.append(base_ep["total"] - ep["total"])
        differs |= any(r["N"] != base for r in rows)
        # held decisions: the horizon changes only at multiples of ``hold``
        Ns = [r["N"] for r in rows]
        assert all(Ns[k] == Ns[k - 1] for k in range(1, len(Ns)) if k % hold)
        assert policy.simulated_steps > len(rows)
    assert differs, "the rollout never left its base horizon: the test episodes do not exercise the choice"


def test_with_only_its_base_as_candidate_the_rollout_is_the_base(cfg):
    env = _env(cfg, "cart_pendulum")
    episode = _episode(env, 5)
    base_rows, _, _ = run_episode(env, FixedHorizon(4), episode)
    rows, _, _ = run_episode(env, RolloutImprovement(env, 4, (4,), hold=1), episode)
    np.testing.assert_array_equal(_totals(rows), _totals(base_rows))


def test_a_learning_terminal_cost_is_refused(cfg):
    env = _env(cfg, "cart_pendulum")
    env.terminal_cost = ValueFunctionLearner(env.plant.model.nz, cfg.value_function, cfg.mpc.gamma)
    env.reset(options={"episode": _episode(env, 0)})
    with pytest.raises(ValueError, match="fixed terminal cost"):
        snapshot(env)
    with pytest.raises(ValueError, match="hold"):
        RolloutImprovement(env, 3, (3,), hold=0)


def test_the_value_function_matrix_takes_its_diagonal_from_the_fixed_horizons_and_breaks_ties():
    from ahmpc.stages.evaluate_headroom import best_pair, vf_matrix

    def rows(N, vf_N, totals):
        return [{"N_fixed": N, "vf_N": vf_N, "replicate": r, "episode": e, "total": t}
                for r, per in enumerate(totals) for e, t in enumerate(per)]

    fixed = pd.DataFrame(rows(5, None, [[4, 6], [5, 5]]) + rows(10, None, [[3, 3], [3, 3]])).drop(columns="vf_N")
    pairs = pd.DataFrame(rows(5, 10, [[2, 4], [3, 3]]) + rows(10, 5, [[3, 3], [3, 3]]))
    m = vf_matrix(fixed, pairs).set_index(["N", "vf_N"])
    assert m.loc[(5, 5)].validation_mean_total == 5 and m.loc[(5, 10)].validation_mean_total == 3
    assert (m.runs == 4).all()
    # (5, 10) 3.0, (10, 10) 3.0 and (10, 5) 3.0 tie: the shorter N wins
    assert best_pair(m.reset_index()) == (5, 10)
    # among pairs of one N, its own value function wins a tie, then the shorter source
    tie = pd.DataFrame({"N": [10, 10, 10], "vf_N": [5, 10, 20], "validation_mean_total": [1.0, 1.0, 1.0]})
    assert best_pair(tie) == (10, 10)
    assert best_pair(tie[tie.vf_N != 10]) == (10, 5)
