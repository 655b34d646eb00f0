"""The MPC a process shares between jobs (:func:`ahmpc.mpc.shared_mpc`): one per configuration,
and a job's steps do not depend on what the MPC solved before it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

import ahmpc.mpc as mpc_module
from ahmpc.agents import FixedHorizon
from ahmpc.config import SYSTEMS, with_solver_options
from ahmpc.envs.horizon import make_horizon_env
from ahmpc.mpc import make_mpc, shared_mpc
from ahmpc.rollout.episode_sets import draw_test_set
from ahmpc.rollout.evaluate import evaluate_policy
from ahmpc.rollout.jobs import evaluate_job
from ahmpc.value_function import QuadraticValueFunction

pytestmark = [pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning")]


@pytest.fixture(autouse=True)
def empty_cache(monkeypatch):
    """Each test starts with no shared MPC, and leaves none behind for other tests."""
    monkeypatch.setattr(mpc_module, "_shared", type(mpc_module._shared)())


def test_one_mpc_per_configuration(cfg):
    a = shared_mpc(cfg, "cart_pendulum")
    assert shared_mpc(cfg, "cart_pendulum") is a
    assert shared_mpc(cfg, "collision_avoidance") is not a
    changed = with_solver_options(cfg, ["cart_pendulum"], max_iter=cfg.mpc.cart_pendulum.max_iter + 1)
    other = shared_mpc(changed, "cart_pendulum")
    assert other is not a and other.cfg.max_iter == cfg.mpc.cart_pendulum.max_iter + 1
    assert shared_mpc(cfg, "cart_pendulum") is a


def test_only_the_most_recently_used_are_kept(cfg, monkeypatch):
    monkeypatch.setattr(mpc_module, "SHARED_MPCS", 2)
    configs = [with_solver_options(cfg, ["cart_pendulum"], max_iter=50 + i) for i in range(3)]
    first = shared_mpc(configs[0], "cart_pendulum")
    second = shared_mpc(configs[1], "cart_pendulum")
    assert shared_mpc(configs[0], "cart_pendulum") is first  # used again: now the most recent
    third = shared_mpc(configs[2], "cart_pendulum")  # evicts configs[1], the least recently used
    assert len(mpc_module._shared) == 2
    assert shared_mpc(configs[0], "cart_pendulum") is first
    assert shared_mpc(configs[2], "cart_pendulum") is third
    rebuilt = shared_mpc(configs[1], "cart_pendulum")  # evicted: built again, evicting configs[0]
    assert rebuilt is not second and len(mpc_module._shared) == 2
    assert shared_mpc(configs[2], "cart_pendulum") is third


@pytest.mark.parametrize("system", SYSTEMS)
def test_a_job_on_a_used_mpc_gives_a_fresh_mpcs_steps(cfg, system, tmp_path):
    """The job runs after other jobs (other horizons and episodes, with and without a value
    function) on the shared MPC; its rows equal the same job on an MPC built for it alone."""
    small = replace(cfg, test=replace(cfg.test, episodes=2), **{system: replace(getattr(cfg, system), max_steps=15)})
    episodes = draw_test_set(small, system)
    nz = make_horizon_env(small, system).plant.model.nz
    B = np.random.default_rng(3).normal(size=(nz, nz))
    vf_path = tmp_path / "value_function.json"
    QuadraticValueFunction(P=0.1 * B @ B.T, q=np.zeros(nz), c=0.0).save(vf_path)
    labels = {"policy": "N=6"}

    def job(N, eps, use_vf):
        steps, _ = evaluate_job(small, system, FixedHorizon(N), str(vf_path), use_vf, eps, labels, None)
        return steps.drop(columns=["solve_time_s"])

    # the jobs before use the same horizon's solver (the state it could carry) and another one
    job(6, episodes[1:], False)
    job(9, episodes[:1], True)
    job(6, episodes[:1], True)
    shared = job(6, episodes, True)
    assert len(mpc_module._shared) == 1  # all the jobs ran on one MPC
    assert 6 in mpc_module._shared[next(iter(mpc_module._shared))]._ocps
    fresh_env = make_horizon_env(small, system, make_mpc(small, system),
                                 terminal_cost=QuadraticValueFunction.load(vf_path))
    fresh, _ = evaluate_policy(fresh_env, FixedHorizon(6), episodes, {**labels, "vf": True})
    assert set(shared.episode) == {0, 1}
    pd.testing.assert_frame_equal(shared, fresh.drop(columns=["solve_time_s"]))
