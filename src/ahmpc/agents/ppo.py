"""The categorical horizon policy (``learner.action: grid``): stable-baselines3's PPO on the grid of horizons.

SAC acts in a continuous space; a choice among the fixed horizons of ``collect.horizons`` is a
categorical distribution, learned here by PPO (the successor of the paper, Bøhn et al. 2021,
trained PPO on a discrete horizon distribution). Its settings are section ``ppo`` of
``params.yaml``; learning rate, discount (``sac.gamma ** learner.hold``, as SAC's), layer
widths (``sac.policy_layers`` for the policy, ``sac.critic_layers`` for the value network) and
seeds are ``sac``'s, so the two learners differ in the action and the algorithm only.

A saved policy (:func:`save_ppo`) is a safetensors file of :mod:`ahmpc.artifacts` like a SAC
policy's: the policy network's weights (with ``actor_only`` without the value network), the
observation space, the number of actions and the layer widths; :func:`load_ppo` rebuilds it
on the CPU, acting deterministically (the most probable horizon) through ``predict``.
"""

from __future__ import annotations

from pathlib import Path
import numpy as np

from ahmpc.agents.sac import ModelFileError, horizon_observation_shape, sac_seed
from ahmpc.artifacts import ArtifactError, flatten, read_tensors, unflatten, write_tensors

PPO_KIND, PPO_VERSION = "PPO policy", 1  # the header of a saved model (ahmpc.artifacts)
VALUE_KEYS = ("mlp_extractor.value_net.", "value_net.")  # the critic's part of the policy's state


def _net_arch(cfg) -> dict[str, list[int]]:
    return {"pi": list(cfg.sac.policy_layers), "vf": list(cfg.sac.critic_layers)}


def make_ppo(cfg, env, seed: int, system: str):
    """PPO (stable-baselines3, torch, on the CPU) with section ``ppo`` and ``sac``'s shared settings."""
    from stable_baselines3 import PPO

    p = cfg.ppo
    return PPO("MlpPolicy", env, learning_rate=cfg.sac.learning_rate, n_steps=p.n_steps, batch_size=p.batch_size,
               n_epochs=p.n_epochs, gamma=cfg.sac.gamma ** cfg.learner.hold, gae_lambda=p.gae_lambda,
               clip_range=p.clip_range, ent_coef=p.ent_coef, seed=sac_seed(seed, system), device="cpu", verbose=0,
               policy_kwargs={"net_arch": _net_arch(cfg)})


def save_ppo(model, path: str | Path, actor_only: bool = False) -> Path:
    """Save ``model``'s policy as the safetensors file ``path``: its weights (without the value
    network if ``actor_only``), spaces and layer widths; unless ``actor_only`` also the
    optimiser's state and the step counters. Identical models give identical bytes."""
    state = {k: v for k, v in model.policy.state_dict().items()
             if not (actor_only and k.startswith(VALUE_KEYS))}
    tensors: dict[str, np.ndarray] = {}
    weights = flatten(state, "policy", tensors)
    space = model.observation_space
    tensors["observation_space/low"], tensors["observation_space/high"] = np.asarray(space.low), np.asarray(space.high)
    arch = model.policy.net_arch
    header = {"kind": PPO_KIND, "version": PPO_VERSION, "policy_kwargs": {"net_arch": {k: [int(n) for n in v]
                                                                                       for k, v in arch.items()}},
              "observation_dtype": str(space.dtype), "n_actions": int(model.action_space.n), "policy": weights,
              "contents": "actor" if actor_only else "training state"}
    if not actor_only:
        header["optimizer"] = flatten(model.policy.optimizer.state_dict(), "optimizer", tensors)
        header["counters"] = {"num_timesteps": int(model.num_timesteps), "n_updates": int(model._n_updates)}
    return write_tensors(path, tensors, header)


def load_ppo(path: str | Path, cfg=None, system: str | None = None):
    """The deterministic-acting policy of a file written by :func:`save_ppo`, on the CPU; with
    ``cfg`` and ``system`` its observation size and number of actions are checked against that
    system's horizon env and ``collect.horizons``. Errors are one-line :class:`ModelFileError`
    messages naming the file."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    path = Path(path)
    try:
        tensors, header = read_tensors(path, PPO_KIND, PPO_VERSION)
    except ArtifactError as exc:
        raise ModelFileError(str(exc)) from None
    obs_space = spaces.Box(tensors["observation_space/low"], tensors["observation_space/high"],
                           dtype=np.dtype(header["observation_dtype"]))
    policy = ActorCriticPolicy(obs_space, spaces.Discrete(header["n_actions"]), lambda _: 0.0, **header["policy_kwargs"])
    try:
        missing, unexpected = policy.load_state_dict(unflatten(header["policy"], tensors, torch.from_numpy), strict=False)
    except (RuntimeError, KeyError, TypeError) as exc:
        raise ModelFileError(f"{path}: policy weights do not fit the saved network sizes {header['policy_kwargs']} "
                             f"({type(exc).__name__})") from None
    if unexpected or any(not k.startswith(VALUE_KEYS) for k in missing):
        raise ModelFileError(f"{path}: policy weights do not fit the saved network (missing {missing}, "
                             f"unexpected {unexpected})")
    policy.set_training_mode(False)
    if cfg is not None and system is not None:
        want, got = horizon_observation_shape(cfg, system), tuple(obs_space.shape)
        if got != want:
            raise ModelFileError(f"{path}: trained on observations of shape {got}, but the {system} horizon env "
                                 f"has {want} (a model of another system?)")
        if header["n_actions"] != len(cfg.collect.horizons):
            raise ModelFileError(f"{path}: chooses among {header['n_actions']} horizons, collect.horizons has "
                                 f"{len(cfg.collect.horizons)}")
    return policy
