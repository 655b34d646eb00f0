"""The three stored episode sets (validation, test, evaluation): streams, files, checks."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ahmpc.config import EPISODE_SETS, SYSTEMS, ConfigError, config_from_dict, load_config
from ahmpc.rollout.episode_sets import draw_episode_set, load_episode_set
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import InputError
from ahmpc.stages import make_episode_sets
from ahmpc.stages.inputs import read_episode_set

ROOT = Path(__file__).resolve().parents[1]


def _flat(spec: dict) -> np.ndarray:
    return np.concatenate([np.ravel(np.asarray(v, dtype=float)) for _, v in sorted(spec.items())
                           if np.asarray(v).dtype.kind in "fiub"])


@pytest.fixture(scope="module")
def small(cfg):
    """The study's seeds, 3 episodes per set."""
    return dataclasses.replace(cfg, **{n: dataclasses.replace(cfg.episode_set(n), episodes=3) for n in EPISODE_SETS})


@pytest.mark.parametrize("system", SYSTEMS)
def test_committed_test_set_is_the_one_params_draw(cfg, system, tmp_path):
    """The paper's test set is unchanged: redrawn from ``test.seed`` it is the committed file, byte for byte."""
    committed = Records(ROOT).episode_set(system, "test")
    assert committed == ROOT / "data" / "episode_sets" / "test" / f"{system}.json"
    assert Records(ROOT).test_set(system) == committed
    make_episode_sets.main(["--params", str(ROOT / "params.yaml"), "--root", str(tmp_path)])
    for name in EPISODE_SETS:
        fresh = Records(tmp_path).episode_set(system, name)
        assert fresh.read_bytes() == Records(ROOT).episode_set(system, name).read_bytes(), name
        assert len(load_episode_set(fresh, system)) == cfg.episode_set(name).episodes
        assert json.loads(fresh.read_text())["seed"] == cfg.episode_set(name).seed


@pytest.mark.parametrize("system", SYSTEMS)
def test_sets_are_disjoint_streams(small, system):
    """No episode of one set reappears in another; a set's draw depends on its own seed only."""
    drawn = {n: [_flat(e) for e in draw_episode_set(small, system, n)] for n in EPISODE_SETS}
    for a in EPISODE_SETS:
        for b in EPISODE_SETS:
            if a < b:
                assert not any(np.array_equal(x, y) for x in drawn[a] for y in drawn[b]), (a, b)
    moved = dataclasses.replace(small, validation=dataclasses.replace(small.validation, seed=small.validation.seed + 1))
    again = {n: [_flat(e) for e in draw_episode_set(moved, system, n)] for n in EPISODE_SETS}
    assert not np.array_equal(again["validation"][0], drawn["validation"][0])
    for n in ("test", "evaluation"):  # untouched by the validation seed
        assert all(np.array_equal(x, y) for x, y in zip(drawn[n], again[n], strict=True))
    # more episodes extend a set, the first ones stay
    longer = dataclasses.replace(small, evaluation=dataclasses.replace(small.evaluation, episodes=5))
    ext = [_flat(e) for e in draw_episode_set(longer, system, "evaluation")]
    assert all(np.array_equal(x, y) for x, y in zip(drawn["evaluation"], ext[:3], strict=True))


def test_equal_seeds_are_refused_naming_the_key():
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["evaluation"]["seed"] = raw["test"]["seed"]
    with pytest.raises(ConfigError, match=r"'evaluation.seed' must be distinct from test.seed"):
        config_from_dict(raw, "params.yaml")


def test_unknown_set_name_is_refused(tmp_path, cfg):
    with pytest.raises(ValueError, match="unknown episode set 'train'"):
        Records(tmp_path).episode_set("cart_pendulum", "train")
    with pytest.raises(ConfigError, match="episode set"):
        cfg.episode_set("train")


def test_missing_set_names_the_file(cfg, tmp_path):
    with pytest.raises(InputError, match=r"episode_sets/validation/cart_pendulum.json: validation set not found; "
                                         r"run `dvc repro make_episode_sets`"):
        read_episode_set(cfg, tmp_path, "cart_pendulum", "validation")


def test_params_files_agree_on_the_sets():
    project, package = load_config(ROOT / "params.yaml"), load_config(ROOT / "src" / "ahmpc" / "params.yaml")
    for name in EPISODE_SETS:
        assert project.episode_set(name) == package.episode_set(name)
    assert (project.validation.episodes, project.test.episodes, project.evaluation.episodes) == (20, 10, 50)
