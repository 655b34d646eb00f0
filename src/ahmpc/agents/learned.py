"""The learned horizon policy's algorithm, by ``learner.action``: SAC (:mod:`ahmpc.agents.sac`)
for the continuous actions, PPO (:mod:`ahmpc.agents.ppo`) for the categorical ``grid``."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def make_agent(cfg, env, seed: int, system: str, replay_buffer_class: Any = None):
    """The learner of ``cfg.learner``: PPO for the categorical ``grid`` action, else SAC
    (:func:`ahmpc.agents.sac.make_sac`, ``replay_buffer_class`` its buffer)."""
    if cfg.learner.algorithm == "ppo":
        from ahmpc.agents.ppo import make_ppo

        return make_ppo(cfg, env, seed, system)
    from ahmpc.agents.sac import make_sac

    return make_sac(cfg, env, seed, system, replay_buffer_class=replay_buffer_class)


def save_policy(model, path: str | Path, actor_only: bool = False) -> Path:
    """:func:`ahmpc.agents.ppo.save_ppo` or :func:`ahmpc.agents.sac.save_sac`, by the model's algorithm."""
    from stable_baselines3 import PPO

    if isinstance(model, PPO):
        from ahmpc.agents.ppo import save_ppo

        return save_ppo(model, path, actor_only)
    from ahmpc.agents.sac import save_sac

    return save_sac(model, path, actor_only)


def load_policy(path: str | Path, cfg, system: str | None = None):
    """The saved policy of ``cfg.learner``'s algorithm (:func:`ahmpc.agents.ppo.load_ppo`, or
    :func:`ahmpc.agents.sac.load_sac` with ``cfg.sac.backend``)."""
    if cfg.learner.algorithm == "ppo":
        from ahmpc.agents.ppo import load_ppo

        return load_ppo(path, cfg, system)
    from ahmpc.agents.sac import load_sac

    return load_sac(path, cfg.sac.backend, cfg, system)
