"""Shared fixtures: the study's configuration, loaded once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from ahmpc.config import SYSTEMS, Config, load_config, with_solver_options

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


@pytest.fixture(scope="session")
def cfg() -> Config:
    """``params.yaml`` with the MPC on CasADi's VM (``jit: false``), so the tests compile nothing
    on a fresh machine; ``tests/test_compiled.py`` checks that the compiled functions reach
    the same optimum. Frozen dataclasses, so sharing it across modules is safe."""
    return with_solver_options(load_config(PARAMS), SYSTEMS, jit=False)
