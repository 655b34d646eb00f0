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


def replicate_seed(seed: int, replicate: int) -> int:
    """Root seed of independent replicate ``replicate`` of a stage whose root seed is ``seed``.

    Replicate 0 is ``seed`` itself (so the results from before replicates existed are replicate
    0 of the new ones, bit for bit); replicate ``r >= 1`` draws its root seed from the
    ``"replicate"`` stream of ``seed``, so every replicate has its own streams downstream.
    """
    if replicate < 0:
        raise ValueError(f"replicate must be >= 0, got {replicate}")
    if replicate == 0:
        return int(seed)
    return int(seed_sequence(seed, "replicate", replicate).generate_state(1, dtype=np.uint32)[0])
