"""The learner's options (``learner`` in params.yaml): residual action, hold, observation extras,
the value-function-aged replay buffer, checkpoint selection, RL against its step-0 policy, the
horizon diagnostics, and the learner ablations' plan and selection rule."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from gymnasium import spaces

from ahmpc.agents.sac import (SACHorizon, horizon_observation_shape, make_sac, value_function_aged_buffer,
                              zero_mean_layer)
from ahmpc.analysis.intervals import ablation_comparisons
from ahmpc.analysis.metrics import (horizon_distribution, horizon_state_correlation, loss_breakdown, score_matrices_of,
                                   rl_vs_step0)
from ahmpc.analysis.statistics import ablation_defaults, chosen_recipe
from ahmpc.config import LEARNER_ABLATIONS, ablations_of, replaced_at
from ahmpc.envs.horizon import make_horizon_env, residual_horizon
from ahmpc.rollout.episode_sets import draw_test_set
from ahmpc.rollout.evaluate import evaluate_policy
from ahmpc.rollout.records import RL, RL_STEP0
from ahmpc.stages.learner_ablations import plan
from ahmpc.train import CHECKPOINT_ROWS, chosen_checkpoint, train_horizon_policy

pytestmark = [pytest.mark.filterwarnings("ignore:.*WARN.*:UserWarning"),
              pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning"),
              pytest.mark.filterwarnings("ignore:value function fit:RuntimeWarning")]
H_MAX = 10


@pytest.fixture(scope="module")
def small(cfg):
    """The study's settings with a short horizon range (few NLPs to build) and tiny SAC budgets."""
    return dataclasses.replace(
        cfg, mpc=dataclasses.replace(cfg.mpc, horizon_max=H_MAX),
        sac=dataclasses.replace(cfg.sac, learning_starts=30, eval_every=60, backend="sbx"),
        value_function=dataclasses.replace(cfg.value_function, refit_every=40, min_samples=30))


def with_learner(cfg, **changes):
    return dataclasses.replace(cfg, learner=dataclasses.replace(cfg.learner, **changes))


# ------------------------------------------------------------------------------ residual action
@pytest.mark.parametrize("N_star", [1, 4, 10])
@pytest.mark.parametrize("delta", [0.4, 3.0, 25.0])
def test_residual_action_starts_at_N_star_and_stays_in_bounds(N_star, delta):
    assert residual_horizon(0.0, N_star, delta, H_MAX) == N_star
    grid = np.linspace(-1.5, 1.5, 301)  # beyond [-1, 1]: clipped first
    Ns = [residual_horizon(a, N_star, delta, H_MAX) for a in grid]
    assert all(1 <= N <= H_MAX for N in Ns)
    assert all(b >= a for a, b in zip(Ns, Ns[1:]))  # monotone in the action
    assert residual_horizon(7.0, N_star, delta, H_MAX) == residual_horizon(1.0, N_star, delta, H_MAX)


def test_residual_action_known_values_and_clipping():
    assert [residual_horizon(a, 4, 3.0, H_MAX) for a in (-1.0, -0.5, 0.0, 0.5, 1.0)] == [1, 3, 4, 6, 7]
    assert residual_horizon(1.0, 8, 30.0, H_MAX) == H_MAX
    assert residual_horizon(-1.0, 3, 30.0, H_MAX) == 1


@pytest.mark.parametrize("backend", ["sbx", "sb3"])
def test_zero_mean_layer_makes_the_untrained_policy_choose_N_star(small, backend):
    c = with_learner(dataclasses.replace(small, sac=dataclasses.replace(small.sac, backend=backend)),
                     action="residual")
    env = make_horizon_env(c, "cart_pendulum", learner=c.learner, N_star=6)
    model = make_sac(c, env, 0, "cart_pendulum")
    zero_mean_layer(model)
    policy = SACHorizon(model, H_MAX, env=env)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for o in [obs, *rng.normal(0, 3, (20, obs.size)).astype(np.float32)]:
        assert policy.horizon(o) == 6


def test_a_residual_env_needs_N_star(small):
    c = with_learner(small, action="residual")
    with pytest.raises(ValueError, match="N\\*"):
        make_horizon_env(c, "cart_pendulum", learner=c.learner, N_star=None)


# ------------------------------------------------------------------------------------- hold
class ScriptedModel:
    """A stand-in for a SAC model: a new action from ``rng`` at every call of ``predict``."""

    def __init__(self, seed: int):
        self.rng, self.calls = np.random.default_rng(seed), 0

    def predict(self, obs, deterministic=True):
        self.calls += 1
        return np.array([self.rng.uniform(-1, 1)], dtype=np.float32), None


@pytest.mark.parametrize("hold", [1, 3, 7])
def test_hold_keeps_the_horizon_for_k_steps(small, hold):
    c = with_learner(small, hold=hold)
    env = make_horizon_env(c, "cart_pendulum", learner=c.learner)
    episodes = draw_test_set(c, "cart_pendulum")[:1]
    model = ScriptedModel(1)
    steps, _ = evaluate_policy(env, SACHorizon(model, H_MAX, env=env), episodes, {"seed": 0})
    N, t = steps.N.to_numpy(), steps.t.to_numpy()
    decisions = np.flatnonzero(np.r_[True, (t[1:] % hold) == 0])
    assert model.calls == len(decisions) == int(np.ceil(len(t) / hold))
    for start, end in zip(decisions, list(decisions[1:]) + [len(N)]):
        assert (N[start:end] == N[start]).all() and end - start <= hold


def test_a_training_step_applies_its_horizon_for_k_steps(small):
    c = with_learner(small, hold=4)
    env = make_horizon_env(c, "cart_pendulum", learner=c.learner)
    env.reset(seed=5)
    seen, rewards = [], []
    step = env.step_horizon

    def recorded(N):
        out = step(N)
        seen.append(N)
        rewards.append(out[1])
        return out

    env.step_horizon = recorded
    _, reward, terminated, truncated, _ = env.step(np.array([0.3]))
    assert env.plant.t == 4 or terminated or truncated
    assert len(seen) == env.plant.t and len(set(seen)) == 1 and env.decides_now()
    # the hold's return, discounted per closed-loop step; SAC discounts the decision by gamma^k
    gamma = c.sac.gamma
    assert reward == pytest.approx(sum(gamma ** i * r for i, r in enumerate(rewards)))
    assert make_sac(c, env, 0, "cart_pendulum").gamma == pytest.approx(gamma ** 4)


# ------------------------------------------------------------------------- observation extras
def test_the_observation_extras_have_the_declared_size_and_values(small):
    c = with_learner(small, previous_N=True, observations=("time", "predicted_cost", "terminal_value",
                                                           "decrease_margin", "obstacles"))
    for system in ("cart_pendulum", "collision_avoidance"):
        env = make_horizon_env(c, system, learner=c.learner)
        obs, _ = env.reset(seed=2)
        assert obs.shape == env.observation_space.shape == horizon_observation_shape(c, system)
        assert np.all(env.extras()[:2] == 0)  # no previous horizon, t = 0
        obs, *_ = env.step_horizon(7)
        extras = env.extras()
        assert extras[0] == pytest.approx(7 / H_MAX) and extras[1] == pytest.approx(1 / env.plant.max_steps)
        assert np.all(np.isfinite(obs))
    plain = make_horizon_env(small, "cart_pendulum")  # no learner: the paper's observation
    assert plain.observation_space.shape[0] + 1 + 4 == horizon_observation_shape(c, "cart_pendulum")[0]


# ----------------------------------------------------------------------------- replay buffer
def test_the_aged_buffer_drops_exactly_the_transitions_older_than_the_value_function():
    Buffer = value_function_aged_buffer()
    buf = Buffer(100, spaces.Box(-np.inf, np.inf, (1,), np.float32), spaces.Box(-1, 1, (1,), np.float32), device="cpu")
    versions = [0, 0, 0, 1, 1, 1, 1, 3, 3, 5]
    for i, v in enumerate(versions):
        o = np.array([[float(i)]], dtype=np.float32)
        buf.add(o, o, np.zeros((1, 1), np.float32), np.zeros(1), np.zeros(1), [{"vf_version": v}])
        kept = [j for j, w in enumerate(versions[:i + 1]) if w == v]  # the transitions of the current version
        assert buf.size() == len(kept)
        assert buf.observations[:buf.size(), 0, 0].tolist() == [float(j) for j in kept]
    assert buf.dropped == len(versions) - 1  # everything but the last transition was dropped at some point


# ---------------------------------------------------------------------- checkpoint selection
@pytest.mark.parametrize("totals, expected", [
    ([5.0, 6.0, 7.0], 0),  # the untrained actor is best
    ([9.0, 4.0, 6.0, 4.5], 2000),
    ([9.0, 4.0, 4.0, 8.0], 2000),  # ties: the earlier step
    ([9.0, 8.0, 7.0, 1.0], 6000),
])
def test_checkpoint_selection_picks_the_best_validation_mean(totals, expected):
    curve = pd.DataFrame({"step": [2000 * i for i in range(len(totals))], "total": totals})
    assert chosen_checkpoint(curve, "validation") == expected
    assert chosen_checkpoint(curve.sample(frac=1, random_state=0), "validation") == expected  # order-free
    assert chosen_checkpoint(curve, "last") == 2000 * (len(totals) - 1)


def test_a_short_run_keeps_the_checkpoint_the_rule_picks_and_is_reproducible(small, tmp_path):
    c = with_learner(small, action="residual", hold=2, previous_N=True, buffer="prune", change_penalty=0.01)
    episodes = draw_test_set(c, "cart_pendulum")[:2]
    sets = {"validation": episodes, "test": episodes[:1]}
    runs = [train_horizon_policy(c, "cart_pendulum", 0, sets, tmp_path / d, total_steps=120, progress=False,
                                 N_star=5) for d in "ab"]
    assert runs[0]["buffer_dropped"] > 0
    curve = pd.read_csv(tmp_path / "a" / "validation_curve.csv")
    assert curve.step.tolist() == [0, 60, 120]
    assert runs[0]["chosen_step"] == chosen_checkpoint(curve, "validation")
    assert runs[0]["step0_validation_total"] == curve.total.iloc[0]
    chosen = pd.read_csv(tmp_path / "a" / "validation_episodes.csv")
    assert chosen.total.mean() == pytest.approx(curve.set_index("step").total[runs[0]["chosen_step"]])
    # every checkpoint's validation rows from the one run (what the screen scores every rule from)
    rows = pd.read_csv(tmp_path / "a" / CHECKPOINT_ROWS)
    assert rows.step.unique().tolist() == curve.step.tolist()
    pd.testing.assert_series_equal(rows.groupby("step").total.mean(), curve.set_index("step").total)
    pd.testing.assert_frame_equal(rows[rows.step == runs[0]["chosen_step"]].reset_index(drop=True), chosen)
    # without a test set (the screen) no training curve is scored, and the validation scores are the same
    alone = train_horizon_policy(c, "cart_pendulum", 0, {"validation": episodes}, tmp_path / "c", total_steps=120,
                                 progress=False, N_star=5)
    assert not (tmp_path / "c" / "curve.csv").exists() and alone["final_test_total"] is None
    measured = ["wall_s", "mean_solve_time_ms"]
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "c" / CHECKPOINT_ROWS).drop(columns=measured, errors="ignore"),
                                  rows.drop(columns=measured, errors="ignore"))
    for name in ("curve.csv", "validation_curve.csv", "validation_episodes.csv"):
        a, b = (pd.read_csv(tmp_path / d / name) for d in "ab")
        measured = ["wall_s", "mean_solve_time_ms"]  # wall-clock times, the rest is deterministic
        pd.testing.assert_frame_equal(a.drop(columns=measured, errors="ignore"), b.drop(columns=measured, errors="ignore"))
    for name in ("step0/actor.safetensors", "chosen/actor.safetensors", "model.safetensors", "value_function.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert {k: v for k, v in runs[0].items() if k != "wall_s"} == {k: v for k, v in runs[1].items() if k != "wall_s"}


# ------------------------------------------------------------------------- RL against step 0
def _rl_rows(policy: str, totals: np.ndarray) -> pd.DataFrame:
    """Episode rows of kind rl: ``totals`` (seeds, episodes)."""
    seeds, episodes = np.meshgrid(range(totals.shape[0]), range(totals.shape[1]), indexing="ij")
    return pd.DataFrame({"policy": policy, "kind": "rl", "vf": True, "seed": seeds.ravel(), "replicate": -1,
                         "episode": episodes.ravel(), "total": totals.ravel()})


def test_rl_against_step0_is_paired_by_seed_and_episode(cfg):
    rng = np.random.default_rng(0)
    step0 = rng.uniform(50, 150, (3, 12))
    seed_effect = np.array([[1.0], [4.0], [-2.0]])  # per seed: how much training changed the policy
    chosen = step0 - seed_effect
    eps = pd.concat([_rl_rows(RL_STEP0, step0), _rl_rows(RL, chosen)]).sample(frac=1, random_state=1)
    boot = {"seed": cfg.statistics.seed, "reps": 200, "confidence": 0.95}
    c = rl_vs_step0(score_matrices_of(eps), boot)
    assert c.gain == pytest.approx(seed_effect.mean())
    assert c.paired_runs  # seed s of both sides drawn together
    # the episodes' spread cancels in the pairing: the interval only reflects the seeds' spread
    lo, hi = c.gain_ci_whole_runs
    assert seed_effect.min() - 1e-9 <= lo <= c.gain <= hi <= seed_effect.max() + 1e-9
    assert np.allclose(c.episode_gain, seed_effect.mean())
    assert rl_vs_step0({f"{RL}/vf": chosen}, boot) is None  # no step-0 records: no comparison


# ----------------------------------------------------------------------------- diagnostics
def test_horizon_diagnostics_on_hand_made_steps():
    rows = []
    for seed, sign in ((0, 1), (1, -1)):
        for t in range(40):
            x0 = t / 10
            rows.append({"policy": RL, "vf": True, "seed": seed, "t": t, "x0": x0, "x1": 1.0,
                         "N": 1 + t if sign > 0 else 40 - t})
    rows.append({"policy": "N=5", "vf": True, "seed": -1, "t": 0, "x0": 0.0, "x1": 1.0, "N": 5})  # not RL
    steps = pd.DataFrame(rows)
    rho = horizon_state_correlation(steps).set_index("feature")
    assert rho.loc["x0", "per_seed"] == {0: pytest.approx(1.0), 1: pytest.approx(-1.0)}
    assert rho.loc["x0", "mean_rho"] == pytest.approx(0.0) and rho.loc["x0", "min_rho"] == pytest.approx(-1.0)
    assert np.isnan(rho.loc["x1", "mean_rho"])  # a constant feature has no rank correlation
    dist = horizon_distribution(steps, N_star=10).set_index("seed")
    assert dist.loc["all", "steps"] == 80
    for seed in ("0", "1", "all"):  # horizons 1..40 in every seed
        assert dist.loc[seed, "share_below_N_star"] == pytest.approx(9 / 40)
        assert dist.loc[seed, "share_at_N_star"] == pytest.approx(1 / 40)
        assert dist.loc[seed, "share_above_N_star"] == pytest.approx(30 / 40)
        assert dist.loc[seed, "q50"] == 20.5 and dist.loc[seed, "mean"] == 20.5


def test_the_loss_breakdown_adds_up_and_finds_the_worst_episodes():
    rows = []
    for e in range(20):  # N* = 10: performance 10, computation 2 in every episode and replicate
        rows += [{"policy": "N=10", "kind": "fixed", "N_fixed": 10, "vf": True, "episode": e, "replicate": r,
                  "performance": 10.0, "computation": 2.0, "constraint": 0.0, "violation": False} for r in range(2)]
        rows.append({"policy": "N=20", "kind": "fixed", "N_fixed": 20, "vf": True, "episode": e, "replicate": 0,
                     "performance": 0.0, "computation": 0.0, "constraint": 0.0, "violation": False})  # not N*
        for seed in range(2):  # RL: 1 cheaper in performance, 0.5 dearer in computation; episode 0 of seed 0 violates
            bad = e == 0 and seed == 0
            rows.append({"policy": RL, "kind": "rl", "N_fixed": -1, "vf": True, "episode": e, "seed": seed,
                         "performance": 9.0, "computation": 2.5, "constraint": 100.0 if bad else 0.0, "violation": bad})
        rows.append({"policy": RL, "kind": "rl", "N_fixed": -1, "vf": False, "episode": e, "seed": 0,
                     "performance": 0.0, "computation": 0.0, "constraint": 0.0, "violation": False})  # no value function
    eps = pd.DataFrame(rows)
    eps["total"] = eps.performance + eps.computation + eps.constraint
    lb = loss_breakdown(eps, N_star=10)
    g = lb["mean_gain"]
    assert g["performance"] == pytest.approx(1.0) and g["computation"] == pytest.approx(-0.5)
    assert g["constraint"] == pytest.approx(-50.0 / 20)  # one seed of 2 in one episode of 20
    assert g["total"] == pytest.approx(g["performance"] + g["computation"] + g["constraint"])
    assert lb["violation_share"] == {"RL": pytest.approx(0.5 / 20), "N_star": 0.0}
    # the worst 5 % of 20 episodes is episode 0 (gain 0.5 - 50): its share of the summed loss
    total = 19 * 0.5 + (0.5 - 50)
    assert lb["worst"]["episodes"] == 1 and lb["worst"]["share_of_loss"] == pytest.approx((0.5 - 50) / total)
    better = eps.assign(constraint=0.0)
    better["total"] = better.performance + better.computation
    assert loss_breakdown(better, N_star=10)["worst"]["share_of_loss"] is None  # RL gains: no loss to share
    assert loss_breakdown(eps, N_star=15) is None
    # the results page states the split and the worst episodes' share
    from types import SimpleNamespace
    from ahmpc.analysis.markdown import learner_section

    dist = [{"seed": "0", "steps": 10, "mean": 10.0, "q05": 9.0, "q25": 10.0, "q50": 10.0, "q75": 10.0, "q95": 11.0,
             "share_below_N_star": 0.1, "share_at_N_star": 0.9, "share_above_N_star": 0.0}]
    metrics = {"cart_pendulum": {"rl": {"checkpoint_set": "validation", "chosen_steps": {"0": 0}, "loss_breakdown": lb,
                                        "N_star": 10, "horizon_distribution": dist}}}
    text = "\n".join(learner_section(metrics, {"cart_pendulum": SimpleNamespace(rl_vs_step0=None, rollout_gap=None)}))
    assert "total -2.00 = performance 1.00 + computation -0.5 + constraint -2.50" in text
    assert "| 10.0 % | 90.0 % | 0.0 % |" in text  # shares of steps, unsigned
    assert "RL 2.5 %, N* 0.0 %" in text and "the worst 1 episodes (5 %) carry 124 % of RL's loss" in text


# ---------------------------------------------------------------------------- learner ablations
def test_the_learner_ablations_share_the_default_run_and_vary_one_option(cfg):
    jobs, rows = plan(cfg, ["cart_pendulum"])
    seeds = cfg.ablations.learner_seeds
    options = ablations_of(LEARNER_ABLATIONS)
    variants = sum(len(getattr(cfg.ablations, a.option)) for a in options)
    assert len(rows) == variants * len(seeds)
    distinct = {key for key, _, _ in jobs}
    # one default for all; a checkpoint rule alone is scored from the default runs
    free = len(cfg.ablations.learner_checkpoint) - 1
    assert "default" in distinct and len(distinct) == 1 + variants - len(options) - free
    for key, _, seed in jobs:
        vcfg = jobs[key, "cart_pendulum", seed][0]
        changed = [a.path for a in options if str(ablation_defaults(vcfg)[a.label]) != str(ablation_defaults(cfg)[a.label])]
        assert len(changed) == (0 if key == "default" else 1)


def test_the_rule_replaces_a_default_only_by_a_variant_above_zero(cfg):
    rng = np.random.default_rng(2)
    base = rng.uniform(10, 20, (3, 20))
    rows = []
    for ablation, variant, shift in (("learner_action", "absolute", 0.0), ("learner_action", "residual", -2.0),
                                     ("learner_hold", "1", 0.0), ("learner_hold", "10", 0.0),
                                     ("learner_buffer", "keep", 0.0), ("learner_buffer", "prune", 3.0)):
        noise = rng.normal(0, 0.01, base.shape) if variant == "10" else 0
        t = base + shift + noise
        for s in range(3):
            rows += [{"ablation": ablation, "variant": variant, "N_fixed": -1, "replicate": s, "episode": e,
                      "total": t[s, e]} for e in range(20)]
    defaults = {k: v for k, v in ablation_defaults(cfg).items() if k in ("learner_action", "learner_hold", "learner_buffer")}
    assert defaults == {"learner_action": "absolute", "learner_hold": "1", "learner_buffer": "keep"}
    cmp = ablation_comparisons(pd.DataFrame(rows), defaults, seed=0, reps=200)
    recipe = chosen_recipe(cmp, defaults)
    assert recipe == {"learner_action": "residual", "learner_hold": "1", "learner_buffer": "keep"}
    assert cmp.set_index("variant").loc["residual", "gain"] == pytest.approx(2.0)


def test_every_learner_variant_is_a_valid_configuration(cfg):
    for a in ablations_of(LEARNER_ABLATIONS):
        for v in getattr(cfg.ablations, a.option):
            replaced_at(cfg, a.path, v).learner.validate("learner")


def test_each_seed_trains_with_its_own_collection_replicate_when_frozen():
    from ahmpc.stages.train_horizon_policy import frozen_of

    replicates = (b"r0", b"r1", b"r2")
    assert [frozen_of(replicates, s) for s in range(5)] == [b"r0", b"r1", b"r2", b"r0", b"r1"]
    assert frozen_of(None, 3) is None


# ------------------------------------------------------------- the categorical policy (PPO)
def _grid(small):
    from ahmpc.config import replaced_at as at

    c = at(with_learner(small), "learner.action", "grid")
    return dataclasses.replace(c, collect=dataclasses.replace(c.collect, horizons=(2, 5, 10)),
                               ppo=dataclasses.replace(c.ppo, n_steps=40, batch_size=20))


def test_the_grid_action_is_a_categorical_choice_among_the_collection_horizons(small):
    env = make_horizon_env(_grid(small), "cart_pendulum", learner=_grid(small).learner)
    assert env.action_space.n == 3
    assert [env.action_horizon(a) for a in (0, 1, 2, np.array([2]))] == [2, 5, 10, 10]
    with pytest.raises(ValueError, match="grid needs horizons"):
        make_horizon_env(dataclasses.replace(_grid(small), collect=dataclasses.replace(small.collect, horizons=(5, 50))),
                         "cart_pendulum", learner=_grid(small).learner)


def test_a_ppo_run_saves_a_policy_that_acts_as_trained_and_is_reproducible(small, tmp_path):
    from ahmpc.agents.learned import load_policy
    from ahmpc.agents.sac import ModelFileError

    c = _grid(small)
    episodes = draw_test_set(c, "cart_pendulum")[:2]
    runs = [train_horizon_policy(c, "cart_pendulum", 0, {"validation": episodes}, tmp_path / d, total_steps=80,
                                 progress=False) for d in "ab"]
    rows = pd.read_csv(tmp_path / "a" / CHECKPOINT_ROWS)
    assert rows.step.unique().tolist() == [0, 60, 80]  # every sac.eval_every steps, and the last
    for name in ("step0/actor.safetensors", "chosen/actor.safetensors", "model.safetensors"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert {k: v for k, v in runs[0].items() if k != "wall_s"} == {k: v for k, v in runs[1].items() if k != "wall_s"}
    # the step-0 actor file acts as the untrained PPO of the same seed (its most probable horizon)
    from ahmpc.agents.ppo import make_ppo

    policy = load_policy(tmp_path / "a" / "step0" / "actor.safetensors", c, "cart_pendulum")
    env = make_horizon_env(c, "cart_pendulum", learner=c.learner)
    fresh = make_ppo(c, env, 0, "cart_pendulum")
    obs = np.stack([env.reset(seed=k)[0] + k for k in range(8)])
    actions = [int(policy.predict(o, deterministic=True)[0]) for o in obs]
    assert actions == [int(fresh.predict(o, deterministic=True)[0]) for o in obs]
    assert all(0 <= a < 3 for a in actions)
    # every scored episode used horizons of the grid only
    steps = pd.read_csv(tmp_path / "a" / "validation_episodes.csv")
    assert steps.mean_N.between(2, 10).all()
    # a policy file is checked against the grid it chooses on
    other = dataclasses.replace(c, collect=dataclasses.replace(c.collect, horizons=(2, 5)))
    with pytest.raises(ModelFileError, match="chooses among 3 horizons"):
        load_policy(tmp_path / "a" / "step0" / "actor.safetensors", other, "cart_pendulum")
