"""Strict loading of params.yaml: every bad key fails at once with a message naming it."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
import yaml

from ahmpc.config import Config, ConfigError, config_from_dict, load_config, to_dict

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


@pytest.fixture(scope="module")
def raw() -> dict:
    with PARAMS.open() as fh:
        return yaml.safe_load(fh)


def _modified(raw: dict, dotted: str, value=None, *, delete: bool = False) -> dict:
    """Deep copy of ``raw`` with ``dotted`` (e.g. ``mpc.gamma``) set to ``value`` or deleted."""
    data = copy.deepcopy(raw)
    *parents, leaf = dotted.split(".")
    node = data
    for p in parents:
        node = node[p]
    if delete:
        del node[leaf]
    else:
        node[leaf] = value
    return data


def _raises_naming(data: dict, key: str) -> str:
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data)
    msg = str(exc.value)
    assert f"'{key}" in msg, f"message does not name {key!r}: {msg}"
    return msg


def test_real_params_load():
    cfg = load_config(PARAMS)
    assert isinstance(cfg, Config)
    assert cfg.cart_pendulum.dt == pytest.approx(0.04)
    assert cfg.mpc.horizon_max == 50
    assert cfg.mpc.cart_pendulum.solver in ("fatrop", "ipopt")
    assert all(1 <= N <= cfg.mpc.horizon_max for N in cfg.collect.horizons)
    assert isinstance(cfg.collect.horizons, tuple)


def test_round_trip_through_plain_dict(raw):
    cfg = config_from_dict(raw)
    assert config_from_dict(to_dict(cfg)) == cfg


def test_config_is_frozen(raw):
    cfg = config_from_dict(raw)
    with pytest.raises(Exception):
        cfg.mpc.gamma = 0.5  # type: ignore[misc]


def test_unknown_key_is_named(raw):
    data = _modified(raw, "mpc.gama", 0.97)  # a typo of mpc.gamma
    msg = _raises_naming(data, "mpc.gama")
    assert "unknown" in msg


def test_unknown_top_level_section_is_named(raw):
    data = copy.deepcopy(raw)
    data["extra_section"] = {"a": 1}
    _raises_naming(data, "extra_section")


@pytest.mark.parametrize("key", ["mpc.gamma", "cart_pendulum.dt", "collision_avoidance.bias_mode", "test"])
def test_missing_key_is_named(raw, key):
    msg = _raises_naming(_modified(raw, key, delete=True), key)
    assert "missing" in msg


@pytest.mark.parametrize(
    "key, value",
    [
        ("cart_pendulum.dt", "0.04"),  # a string for a float
        ("mpc.gamma", "high"),
        ("cart_pendulum.max_steps", 100.0),  # a float for an int
        ("cart_pendulum.max_steps", True),  # a bool is not an int
        ("recordings.rerun", "yes"),
        ("collect.horizons", 5),  # a scalar for a list
        ("mpc.cart_pendulum", 3),  # a scalar for a section
        ("cart_pendulum.m", float("nan")),
    ],
)
def test_wrong_type_is_named(raw, key, value):
    _raises_naming(_modified(raw, key, value), key)


def test_wrong_type_inside_list_is_named(raw):
    data = _modified(raw, "collect.horizons", [5, "10", 15])
    _raises_naming(data, "collect.horizons[1]")


@pytest.mark.parametrize(
    "key, value",
    [
        ("cart_pendulum.dt", -0.04),
        ("cart_pendulum.dt", 0.0),
        ("mpc.horizon_max", 0),
        ("mpc.gamma", 1.5),
        ("collect.horizons", []),
        ("mpc.cart_pendulum.solver", "snopt"),
        ("collision_avoidance.bias_mode", "sometimes"),
        ("mpc.collision_avoidance.tol", -1e-6),
        ("cart_pendulum.M", 0.1),  # total mass below the pole mass
    ],
)
def test_out_of_range_is_named(raw, key, value):
    _raises_naming(_modified(raw, key, value), key)


def test_horizon_above_horizon_max_is_named(raw):
    data = _modified(raw, "collect.horizons", [5, 10, 51])
    msg = _raises_naming(data, "collect.horizons")
    assert "horizon_max" in msg


def test_horizons_follow_a_smaller_horizon_max(raw):
    data = _modified(raw, "mpc.horizon_max", 20)
    _raises_naming(data, "collect.horizons")
    data["collect"]["horizons"] = [5, 10, 20]
    _raises_naming(data, "ablations.horizons")
    data["ablations"]["horizons"] = [5, 20]
    _raises_naming(data, "baselines.iterative_deepening.horizons")
    data["baselines"]["iterative_deepening"]["horizons"] = [5, 10, 20]
    _raises_naming(data, "baselines.supervised.horizons")
    data["baselines"]["supervised"]["horizons"] = [5, 10, 20]
    _raises_naming(data, "headroom.rollout.horizons")
    data["headroom"]["rollout"]["horizons"] = [5, 10, 20]
    _raises_naming(data, "baselines.iterative_deepening.vf_horizons")  # 30 and 50 are not collected now
    data["baselines"]["iterative_deepening"]["vf_horizons"] = [10, 20]
    assert config_from_dict(data).mpc.horizon_max == 20


def test_rollout_hold_and_sets_are_checked(raw):
    _raises_naming(_modified(raw, "headroom.rollout.hold", 0), "headroom.rollout.hold")
    _raises_naming(_modified(raw, "headroom.rollout.sets", ["validation"]), "headroom.rollout.sets")


def test_root_must_be_a_mapping():
    with pytest.raises(ConfigError, match="mapping"):
        config_from_dict(None)  # type: ignore[arg-type]  # an empty yaml file


def test_missing_params_file_is_a_clear_error(tmp_path):
    missing = tmp_path / "no_such_params.yaml"
    with pytest.raises(ConfigError, match=re.escape(str(missing))) as exc:
        load_config(missing)
    assert "not found" in str(exc.value)


# ------------------------------------------------------------- the file in every message, new checks


def test_messages_name_the_real_params_file(raw, tmp_path):
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(_modified(raw, "mpc.gamma", 2.0)))
    with pytest.raises(ConfigError) as exc:
        load_config(other)
    assert str(exc.value).startswith(f"{other}: 'mpc.gamma'")
    assert "params.yaml" not in str(exc.value)


@pytest.mark.parametrize("key, value", [
    ("test.seed", -1),
    ("collect.seed", -1),
    ("sac.seeds", [-1]),
    ("sac.seeds", [0, 0]),
    ("sac.policy_layers", []),
    ("sac.critic_layers", [256, 0]),
    ("sac.learning_starts", 30000),  # = total_steps: not one gradient step
    ("sac.batch_size", 200000),  # above buffer_size
    ("cart_pendulum.reference_high", 1.5),  # at eta_max: the reference violates the constraint
    ("cart_pendulum.reference_low", -2.0),
    ("value_function.solver", "NOPE"),
    ("workers.backend", "threads"),
])
def test_values_that_fail_late_are_refused_early(raw, key, value):
    _raises_naming(_modified(raw, key, value), key)


def test_duplicate_key_is_named_with_its_lines(tmp_path):
    text = PARAMS.read_text()
    dup = tmp_path / "dup.yaml"
    dup.write_text(text.replace("  seeds: [0, 1, 2, 3, 4]\n", "  seeds: [0, 1, 2, 3, 4]\n  seeds: [5]\n"))
    with pytest.raises(ConfigError, match=r"dup\.yaml: duplicate key 'seeds' \(line \d+ and line \d+\)"):
        load_config(dup)


def test_malformed_yaml_names_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("mpc: {gamma: 0.97\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: not valid YAML"):
        load_config(bad)


# ------------------------------------------------------------- parameters shipped with the package


def test_package_ships_the_projects_params():
    """One source of truth: the package copy must be byte-equal to the project's params.yaml
    (after editing params.yaml: `cp params.yaml src/ahmpc/params.yaml`)."""
    from ahmpc.config import DEFAULT_PARAMS

    assert DEFAULT_PARAMS.read_bytes() == PARAMS.read_bytes(), "src/ahmpc/params.yaml differs from params.yaml"


def test_default_params_outside_and_inside_a_project(tmp_path, monkeypatch, raw):
    import gymnasium as gym

    import ahmpc.envs  # noqa: F401  (registers the ids)
    from ahmpc.config import DEFAULT_PARAMS, default_params_path

    monkeypatch.chdir(tmp_path)  # no params.yaml here: the package's
    assert default_params_path() == DEFAULT_PARAMS
    env = gym.make("ahmpc/CartPendulum-v0")
    assert env.unwrapped.cfg.max_steps == raw["cart_pendulum"]["max_steps"]
    # a params.yaml in the working directory wins
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(_modified(raw, "cart_pendulum.max_steps", 7)))
    assert load_config().cart_pendulum.max_steps == 7
    assert gym.make("ahmpc/CartPendulum-v0").unwrapped.cfg.max_steps == 7
