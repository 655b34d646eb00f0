"""Stored test sets: every random quantity of every test episode, drawn once from ``test.seed``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ahmpc.config import SYSTEMS, Config
from ahmpc.envs import make_plant, spec_to_json
from ahmpc.evaluation.records import Records
from ahmpc.seeding import seed_sequence


def draw_test_set(cfg: Config, system: str) -> list[dict[str, Any]]:
    """``test.episodes`` episode specs of ``system`` from the test seed stream."""
    rng = np.random.default_rng(seed_sequence(cfg.test.seed, "test", system))
    plant = make_plant(cfg, system)
    return [plant.sample_episode(rng) for _ in range(cfg.test.episodes)]


def save_test_set(episodes: list[dict[str, Any]], path: Path, system: str, seed: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"system": system, "seed": seed, "episodes": [spec_to_json(e) for e in episodes]}))
    tmp.replace(path)


def load_test_set(path: str | Path, system: str | None = None) -> list[dict[str, Any]]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"test set not found: {path} (run `dvc repro make_test_sets`)")
    data = json.loads(path.read_text())
    if system is not None and data.get("system") != system:
        raise ValueError(f"{path} holds a test set of {data.get('system')!r}, expected {system!r}")
    return data["episodes"]


def test_set_path(root: Path, system: str) -> Path:
    """Where the test set of ``system`` lives under the project ``root`` (:class:`Records`)."""
    if system not in SYSTEMS:
        raise ValueError(f"unknown system {system!r}; expected one of {SYSTEMS}")
    return Records(root).test_set(system)
