"""The learner's recipe: the screen's choice on validation is what the study trains and rebuilds."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from ahmpc.analysis.statistics import chosen_recipe, learner_recipe
from ahmpc.config import LEARNER_ABLATIONS, ablations_of, replaced_at, value_at
from ahmpc.stages.recipe import learner_config, read_recipe, recipe_document
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import InputError
from ahmpc.stages.learner_ablations import episode_table, plan
from ahmpc.train import chosen_checkpoint, screened_episodes

SYSTEM = "cart_pendulum"


@pytest.fixture(scope="module")
def quick(cfg):
    """``cfg`` with a small bootstrap (the rule is the same at any size)."""
    return dataclasses.replace(cfg, statistics=dataclasses.replace(cfg.statistics, reps=300))


SEEDS, EPISODES = 3, 20


def screen_rows(shifts: dict[tuple[str, str], float | np.ndarray]) -> pd.DataFrame:
    """Hand-made episode rows of the stage: every (ablation, variant) the shared per-(seed, episode)
    totals plus its shift (a number or a ``(seeds, episodes)`` array)."""
    base = np.random.default_rng(2).uniform(10, 20, (SEEDS, EPISODES))
    return pd.DataFrame([{"ablation": ablation, "variant": variant, "N_fixed": -1, "replicate": s, "episode": e,
                          "total": (base + shift)[s, e]}
                         for (ablation, variant), shift in shifts.items() for s in range(SEEDS) for e in range(EPISODES)])


SHIFTS = {("learner_action", "absolute"): 0.0, ("learner_action", "residual"): -2.0,  # cheaper: replaces
          # cheaper on average, but its interval reaches 0: the default stays
          ("learner_hold", "1"): 0.0, ("learner_hold", "10"): -0.1 + np.random.default_rng(3).normal(0, 1, (SEEDS, EPISODES)),
          ("learner_buffer", "keep"): 0.0, ("learner_buffer", "prune"): 3.0}  # dearer: never replaces


def write_recipe(cfg, root, shifts=SHIFTS) -> dict:
    _, cmp, chosen = learner_recipe(screen_rows(shifts), cfg)
    doc = recipe_document(cfg, SYSTEM, cmp, chosen, [0, 1, 2])
    path = Records(root).learner_recipe(SYSTEM)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return doc


def test_the_recipe_file_replaces_a_default_only_by_a_variant_whose_interval_is_above_zero(quick, tmp_path):
    doc = write_recipe(quick, tmp_path)
    options = {o["ablation"]: o for o in doc["options"]}
    assert [o["ablation"] for o in doc["options"]] == [a.label for a in ablations_of(LEARNER_ABLATIONS)]
    assert doc["chosen_on"] == "validation"
    assert options["learner_action"]["chosen"] == "residual" and options["learner_action"]["replaced"]
    (residual,) = options["learner_action"]["variants"]
    assert residual["gain"] == pytest.approx(2.0) and residual["ci"][0] > 0
    (hold,) = options["learner_hold"]["variants"]
    assert hold["gain"] > 0 and hold["ci"][0] <= 0  # looks better, but not by the rule
    assert options["learner_hold"]["chosen"] == 1 and not options["learner_hold"]["replaced"]
    (prune,) = options["learner_buffer"]["variants"]
    assert prune["ci"][1] < 0 and options["learner_buffer"]["chosen"] == "keep"
    for a in ablations_of(LEARNER_ABLATIONS):  # options without rows: the default, typed as params.yaml holds it
        if a.label not in ("learner_action", "learner_hold", "learner_buffer"):
            assert options[a.label]["chosen"] == options[a.label]["default"]
            assert not options[a.label]["replaced"] and options[a.label]["variants"] == []
    # the file says what the report's rule says (one function for both)
    defaults, cmp, chosen = learner_recipe(screen_rows(SHIFTS), quick)
    assert chosen == chosen_recipe(cmp, defaults)
    spelled = {k: str(tuple(o["chosen"]) if isinstance(o["chosen"], list) else o["chosen"]) for k, o in options.items()}
    assert spelled == chosen


def test_screened_trains_the_defaults_overridden_by_the_file(quick, tmp_path):
    write_recipe(quick, tmp_path)
    chosen = read_recipe(Records(tmp_path).learner_recipe(SYSTEM), SYSTEM)
    screened, files = learner_config(quick, tmp_path, SYSTEM)
    assert files == [Records(tmp_path).learner_recipe(SYSTEM)]
    expected = quick
    for path, value in chosen.items():
        expected = replaced_at(expected, path, tuple(value) if isinstance(value, list) else value)
    assert screened == expected
    assert screened.learner.action == "residual" and quick.learner.action == "absolute"
    assert [a.path for a in ablations_of(LEARNER_ABLATIONS) if value_at(screened, a.path) != value_at(quick, a.path)] \
        == ["learner.action"]
    # defaults: params.yaml's options, and no file is read (none is needed)
    defaults = replaced_at(quick, "learner.recipe", "defaults")
    assert learner_config(defaults, tmp_path / "elsewhere", SYSTEM) == (defaults, [])


def test_a_recipe_that_changes_a_number_or_a_list_is_read_with_its_type(quick, tmp_path):
    shifts = {("learner_total_steps", "30000"): 0.0, ("learner_total_steps", "100000"): -5.0,
              ("learner_observations", "()"): 0.0,
              ("learner_observations", str(quick.ablations.learner_observations[-1])): -5.0}
    write_recipe(quick, tmp_path, shifts)
    screened, _ = learner_config(quick, tmp_path, SYSTEM)
    assert screened.sac.total_steps == 100000
    assert screened.learner.observations == quick.ablations.learner_observations[-1]


@pytest.mark.parametrize("content, says", [
    (None, "not found"),
    ("{not json", "not a learner recipe"),
    (json.dumps({"system": SYSTEM, "chosen_on": "validation"}), "not a learner recipe"),
    (json.dumps({"system": SYSTEM, "chosen_on": "test", "options": []}), "chosen on 'validation' only"),
    (json.dumps({"system": "collision_avoidance", "chosen_on": "validation", "options": []}), "system"),
    (json.dumps({"system": SYSTEM, "chosen_on": "validation", "options": [{"key": "learner.hold", "chosen": "x"}]}),
     "learner.hold"),
    (json.dumps({"system": SYSTEM, "chosen_on": "validation", "options": [{"key": "mpc.gamma", "chosen": 1.0}]}),
     "unknown learner option"),
])
def test_a_missing_or_malformed_recipe_is_one_line_naming_the_file(quick, tmp_path, content, says):
    path = Records(tmp_path).learner_recipe(SYSTEM)
    if content is not None:
        path.parent.mkdir(parents=True)
        path.write_text(content)
    with pytest.raises(InputError) as err:
        learner_config(quick, tmp_path, SYSTEM)
    message = str(err.value)
    assert "\n" not in message and str(path) in message and says in message


def test_the_last_checkpoint_is_scored_from_the_default_runs_and_never_trained(quick):
    cfg = replaced_at(quick, "ablations.learner_checkpoint", ("validation", "last"))
    jobs, rows = plan(cfg, [SYSTEM])
    assert not any("checkpoint" in key for key, _, _ in jobs)  # no run of its own
    assert all(job[0].learner.checkpoint == cfg.learner.checkpoint for job in jobs.values())
    last = [r for r in rows if r[:2] == ("learner_checkpoint", "last")]
    assert [job for _, _, job, _ in last] == [("default", SYSTEM, s) for s in cfg.ablations.learner_seeds]
    assert {rule for *_, rule in last} == {"last"}
    # the table takes the default runs' last-checkpoint rows for it, the cross-fitted ones for the rest
    results = {job: pd.DataFrame({"step": np.repeat([0, 100, 200], 4), "episode": np.tile(range(4), 3),
                                  "total": 10.0 * i + job[2] + np.arange(12.0) % 5})
               for i, job in enumerate(jobs)}
    eps = episode_table(results, rows, SYSTEM).set_index(["ablation", "variant", "replicate"])
    assert "step" in eps.columns  # the checkpoint each row was scored at
    for s in cfg.ablations.learner_seeds:
        default = results["default", SYSTEM, s]
        assert eps.loc[("learner_checkpoint", "last", s), "total"].tolist() == screened_episodes(default, "last").total.tolist()
        kept = screened_episodes(default, "validation").total.tolist()
        assert eps.loc[("learner_checkpoint", "validation", s), "total"].tolist() == kept
        assert eps.loc[("learner_hold", "1", s), "total"].tolist() == kept


def test_the_screen_scores_each_half_at_the_checkpoint_the_other_half_chose():
    # episodes 0, 2 (fold 0) are best at step 100, episodes 1, 3 (fold 1) at step 200
    totals = {0: [5, 6, 5, 6], 100: [1, 9, 1, 9], 200: [8, 2, 8, 2]}
    rows = pd.DataFrame([{"step": step, "episode": e, "total": float(t)} for step, ts in totals.items()
                         for e, t in enumerate(ts)])
    scored = screened_episodes(rows.sample(frac=1, random_state=1), "validation")
    assert scored.episode.tolist() == [0, 1, 2, 3]
    # fold 0 at fold 1's choice (200), fold 1 at fold 0's choice (100): each half scored out of sample
    assert scored.step.tolist() == [200, 100, 200, 100]
    assert scored.total.tolist() == [8.0, 9.0, 8.0, 9.0]
    # on all four episodes the in-sample choice (step 100, mean 5.0, tied with 200) would score 5.0
    assert chosen_checkpoint(rows, "validation") == 100
    last = screened_episodes(rows, "last")
    assert last.step.unique().tolist() == [200] and last.total.tolist() == [8.0, 2.0, 8.0, 2.0]
    with pytest.raises(ValueError, match="at least 2 validation episodes"):
        screened_episodes(rows[rows.episode == 0], "validation")
