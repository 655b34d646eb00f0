"""Input checks of the stages, run before a stage deletes or writes anything.

:func:`read_episode_set` (a stored episode set), :func:`check_value_function` (a stored value
function of the right size; :func:`read_value_functions` reads every collection replicate's),
raise :class:`ahmpc.runtime.cli.InputError` with one line naming the file and field.
Kept apart from :mod:`ahmpc.runtime` so the stages that read only tables (figures, report)
do not depend on the envs and the MPC.
"""

from __future__ import annotations

import json
from pathlib import Path

from ahmpc.config import Config
from ahmpc.runtime.cli import InputError


def read_episode_set(cfg: Config, root: Path, system: str, name: str) -> list[dict]:
    """The stored episode set ``name`` (validation | test | evaluation) of ``system``, checked:
    readable JSON of that system, a non-empty episode list, every episode with the fields a
    freshly drawn one has."""
    from ahmpc.envs import make_plant, spec_to_json
    from ahmpc.rollout.episode_sets import episode_set_rng, load_episode_set
    from ahmpc.rollout.records import Records

    path = Records(root).episode_set(system, name)
    remedy = "run `dvc repro make_episode_sets`"
    if not path.is_file():
        raise InputError(f"{path}: {name} set not found; {remedy}")
    try:
        episodes = load_episode_set(path, system)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno} column {exc.colno}); {remedy}") from None
    except KeyError as exc:
        raise InputError(f"{path}: missing field {exc}; {remedy}") from None
    except (ValueError, AttributeError, TypeError) as exc:  # e.g. the other system's set
        text = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
        raise InputError(f"{text}; {remedy}") from None
    if not isinstance(episodes, list) or not episodes:
        raise InputError(f"{path}: 'episodes' must be a non-empty list, got {episodes!r}; {remedy}")
    # the fields of an episode spec, their shapes and kinds, taken from one drawn as
    # make_episode_sets draws them: a non-finite or mis-shaped entry is refused here, before
    # any solve (a NaN initial state keeps the solver in its first iteration for ever)
    drawn = spec_to_json(make_plant(cfg, system).sample_episode(episode_set_rng(cfg, system, name)))
    for i, episode in enumerate(episodes):
        missing = sorted(set(drawn) - set(episode)) if isinstance(episode, dict) else sorted(drawn)
        if missing:
            raise InputError(f"{path}: 'episodes[{i}]' misses field '{missing[0]}'; {remedy}")
        for field, fresh in drawn.items():
            problem = episode_field_problem(episode[field], fresh)
            if problem:
                raise InputError(f"{path}: 'episodes[{i}].{field}' {problem}; {remedy}")
    return episodes


def episode_field_problem(value: object, fresh: object) -> str | None:
    """What is wrong with a stored episode field ``value`` given the same field ``fresh`` of a
    freshly drawn episode (its JSON form), or ``None``: numbers of the same shape, all finite,
    integers where the draw has integers."""
    import numpy as np

    expected = np.shape(fresh)
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return f"must be numbers of shape {expected}, got {str(value)[:40]!r}"
    if array.shape != expected:
        return f"has shape {array.shape}, a drawn episode has {expected} (drawn with other parameters?)"
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0]
        return f"holds a non-finite number ({array[tuple(bad)]} at index {tuple(int(b) for b in bad)})"
    if isinstance(fresh, int) and not (isinstance(value, int) and not isinstance(value, bool)):
        return f"must be an integer, got {value!r}"
    return None


def check_value_function(cfg: Config, system: str, path: Path, stage: str) -> None:
    """``path`` holds a value function whose ``z`` has the dimension ``system``'s MPC uses."""
    from ahmpc.systems import make_model
    from ahmpc.value_function import QuadraticValueFunction

    remedy = f"run `dvc repro {stage}`"
    if not Path(path).is_file():
        raise InputError(f"{path}: value function not found; {remedy}")
    try:
        vf = QuadraticValueFunction.load(path)
    except (ValueError, KeyError, TypeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a value function ({exc}); {remedy}") from None
    nz = make_model(cfg, system).nz
    if vf.nz != nz:
        raise InputError(f"{path}: value function of a {vf.nz}-dimensional z, but {system}'s MPC takes "
                         f"nz = {nz}; {remedy}")


def read_episode_sets(cfg: Config, root: Path, system: str) -> tuple[dict[str, list[dict]], list[Path]]:
    """Every stored episode set of ``system`` (name -> checked episodes, :func:`read_episode_set`)
    and their files (inputs of a stage's resume fingerprint)."""
    from ahmpc.config import EPISODE_SETS
    from ahmpc.rollout.records import Records

    sets = {name: read_episode_set(cfg, root, system, name) for name in EPISODE_SETS}
    return sets, [Records(root).episode_set(system, name) for name in EPISODE_SETS]


def read_value_functions(cfg: Config, records, system: str, horizons) -> tuple[dict[tuple[int, int], dict[str, bytes]], list[Path]]:
    """The collection value function of every ``(N, replicate)`` for ``N`` in ``horizons``, checked
    (:func:`check_value_function`), as the files of a pool job (``{"value_function.json": bytes}``),
    and their paths."""
    files, paths = {}, []
    for N in horizons:
        for r in range(cfg.collect.replicates):
            path = records.model_fixed_value_function(system, N, r)
            check_value_function(cfg, system, path, f"collect_fixed_horizon@{system}")
            files[N, r] = {"value_function.json": path.read_bytes()}
            paths.append(path)
    return files, paths
