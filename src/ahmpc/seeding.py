"""Seeding: every random draw flows from a root seed in ``params.yaml``.

Streams are split with :class:`numpy.random.SeedSequence`; a purpose string (``"test"``,
``"collect"``, ``"sac"``) and the system are part of the entropy, so the test episodes,
the data-collection episodes and the RL training episodes come from disjoint streams
even when the numeric seeds coincide.
"""

from __future__ import annotations

import zlib

import numpy as np


def _tag(text: str) -> int:
    return zlib.crc32(text.encode())


def seed_sequence(seed: int, purpose: str, *keys: str | int) -> np.random.SeedSequence:
    """Seed sequence of ``purpose`` for the given keys (system, horizon, run seed...)."""
    entropy = [int(seed), _tag(purpose)] + [k if isinstance(k, int) else _tag(k) for k in keys]
    return np.random.SeedSequence(entropy)


def episode_seeds(ss: np.random.SeedSequence, n: int) -> list[int]:
    """``n`` integer seeds for env resets, drawn from ``ss``."""
    return [int(s) for s in ss.generate_state(n, dtype=np.uint32)]
