"""Shared fixtures: the study's configuration, loaded once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from ahmpc.config import Config, load_config

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


@pytest.fixture(scope="session")
def cfg() -> Config:
    """``params.yaml`` (frozen dataclasses, so sharing it across modules is safe)."""
    return load_config(PARAMS)
