"""Stored episode sets: every random quantity of every episode, drawn once and kept in ``data/``.

Three sets per system (``ahmpc.config.EPISODE_SETS``; docs/protocol.md says which decides
what): ``validation``, ``test`` (the paper's 10 episodes) and ``evaluation``. Each is drawn
from its own stream, ``seed_sequence(<set>.seed, <set>, system)``, so the test set is the
one drawn before the other two existed, bit for bit. Files live at
:meth:`ahmpc.rollout.records.Records.episode_set`; the stage ``make_episode_sets`` writes
them and :func:`ahmpc.stages.inputs.read_episode_set` reads them back, checked.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ahmpc.config import EPISODE_SETS, SYSTEMS, Config
from ahmpc.envs import make_plant, spec_to_json
from ahmpc.errors import MissingInput
from ahmpc.rollout.records import Records
from ahmpc.seeding import seed_sequence


def episode_set_rng(cfg: Config, system: str, name: str) -> np.random.Generator:
    """The generator of episode set ``name`` of ``system`` (its own seed stream)."""
    return np.random.default_rng(seed_sequence(cfg.episode_set(name).seed, name, system))


def draw_episode_set(cfg: Config, system: str, name: str) -> list[dict[str, Any]]:
    """``<name>.episodes`` episode specs of ``system`` from the stream of set ``name``."""
    rng = episode_set_rng(cfg, system, name)
    plant = make_plant(cfg, system)
    return [plant.sample_episode(rng) for _ in range(cfg.episode_set(name).episodes)]


def draw_test_set(cfg: Config, system: str) -> list[dict[str, Any]]:
    """The test set (``draw_episode_set(cfg, system, "test")``)."""
    return draw_episode_set(cfg, system, "test")


def save_episode_set(episodes: list[dict[str, Any]], path: Path, system: str, seed: int) -> None:
    """Write a set atomically as ``{"system", "seed", "episodes"}`` (the set's name is its folder)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"system": system, "seed": seed, "episodes": [spec_to_json(e) for e in episodes]}))
    tmp.replace(path)


save_test_set = save_episode_set


def load_episode_set(path: str | Path, system: str | None = None) -> list[dict[str, Any]]:
    """The episodes stored at ``path`` (checked to be ``system``'s when given)."""
    path = Path(path)
    if not path.is_file():
        raise MissingInput(f"episode set not found: {path} (run `dvc repro make_episode_sets`)")
    data = json.loads(path.read_text())
    if system is not None and data.get("system") != system:
        raise ValueError(f"{path} holds an episode set of {data.get('system')!r}, expected {system!r}")
    return data["episodes"]


load_test_set = load_episode_set


def episode_set_path(root: Path, system: str, name: str = "test") -> Path:
    """Where set ``name`` of ``system`` lives under the project ``root`` (:class:`Records`)."""
    if system not in SYSTEMS:
        raise ValueError(f"unknown system {system!r}; expected one of {SYSTEMS}")
    if name not in EPISODE_SETS:
        raise ValueError(f"unknown episode set {name!r}; expected one of {EPISODE_SETS}")
    return Records(root).episode_set(system, name)
