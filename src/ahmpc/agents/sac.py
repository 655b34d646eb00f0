"""The SAC horizon policy, for either backend: build, save, load, and act.

``sac.backend`` (``params.yaml``) picks the implementation of the same algorithm:

* ``sb3``: stable-baselines3's SAC (torch);
* ``sbx``: sbx-rl's SAC (JAX/flax), SB3's algorithm and API with a jitted update (measured
  by ``python -m ahmpc.tools.bench_sac``, ``docs/performance.md``); the study's backend, with
  which the committed records were made (``docs/design_choices.md``).

Both are built by :func:`make_sac` with the paper's settings (docs/design.md §4) and the same seed
(:func:`sac_seed`). :func:`save_sac` writes a byte-reproducible safetensors file
(:mod:`ahmpc.artifacts`: arrays and a JSON header, nothing pickled): the actor's weights, the
spaces and the layer widths, and unless ``actor_only`` the training state (critics, targets,
entropy coefficient, optimiser state, counters). :func:`load_sac` rebuilds the backend's policy
around the actor's weights, executing nothing from the file, and checks the backend and the
observation size against the system the caller expects; :func:`restore_sac` puts a training
state back into a model made by :func:`make_sac`. :class:`SACHorizon` puts either behind the
``HorizonPolicy`` interface (:mod:`ahmpc.agents`).

Differences of sbx's SAC from SB3's at the same arguments (none can be set away in sbx
0.28): the networks are initialised by flax's defaults (LeCun-normal weights, zero biases)
instead of torch's (uniform in +-1/sqrt(fan_in) for weights and biases; so at an all-zero
observation an untrained sbx actor outputs exactly 0 whatever the seed); the squashed
Gaussian's log-density uses the exact tanh Jacobian (tfp's ``Tanh`` bijector) instead of
SB3's ``log(1 - tanh^2 + 1e-6)``; and within one gradient step the order differs: SB3 updates
the entropy coefficient first (then critic, actor, target), sbx updates the critic with the
old coefficient, then the target, then the actor and the coefficient from a fresh action
sample. Everything else is the same: Adam (lr, eps 1e-8) for actor, critics and log-entropy
coefficient (initial 1, target entropy -dim(action)), two critics with clipped double Q,
ReLU, log-std clipped to [-20, 2], soft target update every step with ``tau``, ``gamma``,
``learning_starts``, ``train_freq=1``, ``gradient_steps=1``, SB3's replay buffer.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args, get_type_hints

import numpy as np

from ahmpc.artifacts import ArtifactError, flatten, read_tensors, unflatten, write_tensors
from ahmpc.config import SACConfig
from ahmpc.errors import UserError
from ahmpc.envs.horizon import action_to_horizon
from ahmpc.seeding import seed_sequence

BACKENDS = get_args(get_type_hints(SACConfig)["backend"])  # ("sb3", "sbx"), as params.yaml allows
DEVICES = get_args(get_type_hints(SACConfig)["device"])  # ("auto", "cpu", "cuda")
SAC_KIND, SAC_VERSION = "SAC policy", 1  # the header of a saved model (ahmpc.artifacts)
# one thread; code generated for AVX2 at most (on an AVX-512 CPU too: ahmpc.pin_simd)
_SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1 --xla_cpu_max_isa=AVX2"


class ModelFileError(UserError, ValueError):
    """A saved SAC model that cannot serve the caller: the message names the file."""


def sac_seed(seed: int, system: str) -> int:
    """The integer seed handed to SAC (network init, action noise, replay sampling, env resets) for run ``seed``."""
    return int(seed_sequence(seed, "sac", system).generate_state(1, dtype=np.uint32)[0])


def pin_jax_threads() -> None:
    """One XLA CPU thread (like ``torch.set_num_threads(1)``) unless ``XLA_FLAGS`` is set;
    effective if called before JAX's first computation."""
    os.environ.setdefault("XLA_FLAGS", _SINGLE_THREAD_XLA)


def _sac_class(backend: str):
    if backend == "sb3":
        from stable_baselines3 import SAC
    elif backend == "sbx":
        pin_jax_threads()
        from sbx import SAC
    else:
        raise ValueError(f"sac.backend must be one of {BACKENDS}, got {backend!r}")
    return SAC


def resolve_device(backend: str, device: str) -> str:
    """``auto`` -> ``cuda`` when the backend sees a GPU, else ``cpu``; ``cuda`` without a GPU is an error.

    For ``sbx`` the choice is applied to JAX (its default device; a GPU needs a CUDA build of
    jaxlib, which ``pyproject.toml`` does not pin); SB3 gets it as ``device``.
    """
    if device not in DEVICES:
        raise ValueError(f"sac.device must be one of {DEVICES}, got {device!r}")
    if backend == "sb3":
        import torch

        has_gpu = torch.cuda.is_available()
    else:
        pin_jax_threads()
        import jax

        has_gpu = any(d.platform == "gpu" for d in jax.devices())
    if device == "cuda" and not has_gpu:
        raise ValueError(f"sac.device is cuda but {backend} sees no GPU (use sac.device: auto or cpu)")
    resolved = "cuda" if device == "cuda" or (device == "auto" and has_gpu) else "cpu"
    if backend == "sbx":
        import jax

        jax.config.update("jax_default_device", jax.devices("gpu" if resolved == "cuda" else "cpu")[0])
    return resolved


def make_sac(cfg, env, seed: int, system: str, backend: str | None = None,
             optimizer_kwargs: dict[str, Any] | None = None, replay_buffer_class=None):
    """SAC with the paper's settings (docs/design.md §4); the rest are SB3's SAC-paper defaults.

    ``backend`` overrides ``cfg.sac.backend`` (the benchmark builds both);
    ``optimizer_kwargs`` go to the SB3 policy's Adam (benchmark candidates only);
    ``replay_buffer_class`` replaces SB3's replay buffer (e.g. :class:`ValueFunctionAgedBuffer`).
    """
    s = cfg.sac
    backend = s.backend if backend is None else backend
    SAC = _sac_class(backend)
    device = resolve_device(backend, s.device)
    policy_kwargs: dict[str, Any] = {"net_arch": {"pi": list(s.policy_layers), "qf": list(s.critic_layers)}}
    if optimizer_kwargs:
        policy_kwargs["optimizer_kwargs"] = optimizer_kwargs
    return SAC(
        "MlpPolicy", env,
        learning_rate=s.learning_rate, buffer_size=s.buffer_size, learning_starts=s.learning_starts,
        batch_size=s.batch_size, tau=s.tau, gamma=s.gamma ** cfg.learner.hold, train_freq=1, gradient_steps=1,
        ent_coef="auto", seed=sac_seed(seed, system), device=device if backend == "sb3" else "cpu", verbose=0,
        policy_kwargs=policy_kwargs, replay_buffer_class=replay_buffer_class,
    )


def zero_mean_layer(model) -> None:
    """Set the actor's mean layer (weights and bias) of ``model`` (either backend) to zero, so
    the deterministic action is 0 at every observation until training moves it (the residual
    action then starts at ``N*``); the layers before it and the log-std layer are untouched."""
    if _backend_of(model) == "sbx":
        import jax

        params = model.policy.actor_state.params
        mean = f"Dense_{len(model.policy.net_arch_pi)}"  # the hidden layers, then mean, then log-std
        inner = dict(params["params"])
        inner[mean] = jax.tree.map(jax.numpy.zeros_like, inner[mean])
        model.policy.actor_state = model.policy.actor_state.replace(params={**params, "params": inner})
    else:
        import torch

        with torch.no_grad():
            model.actor.mu.weight.zero_()
            model.actor.mu.bias.zero_()


def value_function_aged_buffer():
    """SB3's replay buffer that keeps only the transitions made under the current value function
    (the class; built here so that SB3 is imported only where SAC is)."""
    from stable_baselines3.common.buffers import ReplayBuffer

    class ValueFunctionAgedBuffer(ReplayBuffer):
        """Every transition carries the value-function version its solves used (``info["vf_version"]``,
        :meth:`ahmpc.envs.horizon.HorizonEnv.step`); the first transition of a newer version
        empties the buffer, so sampling never sees a transition older than the current value
        function. ``dropped`` counts the transitions dropped so far."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.version, self.dropped = 0, 0

        def add(self, obs, next_obs, action, reward, done, infos) -> None:
            version = max(int(info.get("vf_version", 0)) for info in infos)
            if version > self.version:
                self.dropped += self.size()
                self.pos, self.full, self.version = 0, False, version
            super().add(obs, next_obs, action, reward, done, infos)

    return ValueFunctionAgedBuffer


def _box(tensors: dict[str, np.ndarray], name: str, dtype: str):
    from gymnasium import spaces

    return spaces.Box(low=tensors[f"{name}/low"], high=tensors[f"{name}/high"], dtype=np.dtype(dtype))


def _policy_kwargs(model) -> dict[str, Any]:
    """What rebuilds ``model``'s policy networks: their layer widths (everything else is the default)."""
    p = model.policy
    if hasattr(p, "net_arch_pi"):  # sbx
        pi, qf = p.net_arch_pi, p.net_arch_qf
    else:  # sb3 (a list: the same widths for both)
        arch = p.net_arch
        pi, qf = (arch["pi"], arch["qf"]) if isinstance(arch, dict) else (arch, arch)
    return {"net_arch": {"pi": [int(n) for n in pi], "qf": [int(n) for n in qf]}}


def _backend_of(model) -> str:
    return "sbx" if type(model).__module__.startswith("sbx") else "sb3"


def _training_state(model, backend: str) -> dict[str, Any]:
    """Every learned array of ``model`` beyond the actor: critics, targets, entropy coefficient,
    the optimisers' moments and the random keys (sbx)."""
    if backend == "sbx":
        from flax.serialization import to_state_dict

        return {"actor_state": to_state_dict(model.policy.actor_state), "qf_state": to_state_dict(model.policy.qf_state),
                "ent_coef_state": to_state_dict(model.ent_coef_state),
                "keys": {"model": model.key, "policy": model.policy.key, "noise": model.policy.noise_key}}
    state = {"policy": model.policy.state_dict(), "actor_optimizer": model.actor.optimizer.state_dict(),
             "critic_optimizer": model.critic.optimizer.state_dict(), "log_ent_coef": model.log_ent_coef}
    if model.ent_coef_optimizer is not None:
        state["ent_coef_optimizer"] = model.ent_coef_optimizer.state_dict()
    return state


def _actor_params(model, backend: str) -> dict[str, Any]:
    if backend == "sbx":
        from flax.serialization import to_state_dict

        return to_state_dict(model.policy.actor_state.params)
    return model.policy.actor.state_dict()


def save_sac(model, path: str | Path, actor_only: bool = False) -> Path:
    """Save ``model`` (either backend) as the safetensors file ``path`` (:mod:`ahmpc.artifacts`).

    The file holds the actor's weights, the observation and action spaces and the layer
    widths: what :func:`load_sac` needs to act. Unless ``actor_only``, also the training
    state (:func:`restore_sac`): critics and their targets, the entropy coefficient, the
    optimisers' state and the step counters. Identical models give identical bytes (arrays and
    numbers only: no wall-clock time, machine description or process state is written), and
    the file appears atomically.
    """
    backend = _backend_of(model)
    tensors: dict[str, np.ndarray] = {}
    actor = flatten(_actor_params(model, backend), "actor", tensors)
    for name, space in (("observation_space", model.observation_space), ("action_space", model.action_space)):
        tensors[f"{name}/low"], tensors[f"{name}/high"] = np.asarray(space.low), np.asarray(space.high)
    header = {"kind": SAC_KIND, "version": SAC_VERSION, "backend": backend, "policy_kwargs": _policy_kwargs(model),
              "observation_dtype": str(model.observation_space.dtype), "action_dtype": str(model.action_space.dtype),
              "actor": actor, "contents": "actor" if actor_only else "training state"}
    if not actor_only:
        header["training_state"] = flatten(_training_state(model, backend), "state", tensors)
        header["counters"] = {"num_timesteps": int(model.num_timesteps), "n_updates": int(model._n_updates)}
    return write_tensors(path, tensors, header)


def save_actor(model_file: str | Path, path: str | Path) -> Path:
    """The actor part of a saved training state (``model_file``) as its own file ``path``: the
    same bytes as ``save_sac(model, path, actor_only=True)`` of the model saved there."""
    model_file = Path(model_file)
    try:
        tensors, header = read_tensors(model_file, SAC_KIND, SAC_VERSION)
    except ArtifactError as exc:
        raise ModelFileError(str(exc)) from None
    keep = ("actor/", "observation_space/", "action_space/")
    header = {k: v for k, v in header.items() if k not in ("training_state", "counters")}
    return write_tensors(path, {k: v for k, v in tensors.items() if k.startswith(keep)}, {**header, "contents": "actor"})


def _read_sac(path: Path, backend: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    try:
        tensors, header = read_tensors(path, SAC_KIND, SAC_VERSION)
    except ArtifactError as exc:
        raise ModelFileError(str(exc)) from None
    saved = header.get("backend")
    if saved != backend:
        raise ModelFileError(f"{path}: saved by the {saved} backend, but sac.backend is {backend}; "
                             f"set sac.backend: {saved} or retrain")
    return tensors, header


def _build_policy(path: Path, backend: str, tensors: dict[str, np.ndarray], header: dict[str, Any]):
    """The policy networks (critics included, untrained) of a saved model, on the CPU, with its actor's weights."""
    obs_space = _box(tensors, "observation_space", header["observation_dtype"])
    act_space = _box(tensors, "action_space", header["action_dtype"])
    kwargs = header["policy_kwargs"]
    try:
        if backend == "sbx":
            import jax
            from flax.serialization import from_state_dict
            from sbx.sac.policies import SACPolicy

            resolve_device("sbx", "cpu")
            policy = SACPolicy(obs_space, act_space, lambda _: 0.0, **kwargs)
            policy.build(jax.random.PRNGKey(0), lambda _: 0.0, 0.0)
            params = from_state_dict(policy.actor_state.params, unflatten(header["actor"], tensors, jax.numpy.asarray))
            _same_shapes(policy.actor_state.params, params)
            policy.actor_state = policy.actor_state.replace(params=params)
        else:
            import torch
            from stable_baselines3.sac.policies import SACPolicy

            policy = SACPolicy(obs_space, act_space, lambda _: 0.0, **kwargs)
            policy.actor.load_state_dict(unflatten(header["actor"], tensors, torch.from_numpy), strict=True)
            policy.set_training_mode(False)
    except (KeyError, ValueError, RuntimeError, TypeError) as exc:
        raise ModelFileError(f"{path}: actor weights do not fit the saved network sizes {kwargs} "
                             f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    return policy


def _same_shapes(target, loaded) -> None:
    import jax

    for a, b in zip(jax.tree.leaves(target), jax.tree.leaves(loaded)):
        if np.shape(a) != np.shape(b):
            raise ValueError(f"an array of shape {np.shape(b)} where {np.shape(a)} belongs")


def horizon_observation_shape(cfg, system: str) -> tuple[int, ...]:
    """The learned policy's observation shape (plant observation, last input and the extras of
    ``cfg.learner``: :func:`ahmpc.envs.horizon.extras_size`) without building an MPC."""
    from ahmpc.envs import make_plant
    from ahmpc.envs.horizon import extras_size

    plant = make_plant(cfg, system)
    return (plant.observation_space.shape[0] + plant.model.nu + extras_size(cfg.learner, plant),)


def load_sac(path: str | Path, backend: str, cfg=None, system: str | None = None):
    """The deterministic-acting policy of a file written by :func:`save_sac` with ``backend``, on the CPU.

    Returns the backend's SAC policy (``predict(obs, deterministic=True)`` as the SAC model's)
    with the saved actor weights; nothing in the file is executed. With ``cfg`` and ``system``
    the observation size is checked against that system's horizon env. Errors (missing,
    foreign or corrupt file, other backend, other system) are one-line
    :class:`ModelFileError` messages naming the file.
    """
    path = Path(path)
    tensors, header = _read_sac(path, backend)
    policy = _build_policy(path, backend, tensors, header)
    if cfg is not None and system is not None:
        want, got = horizon_observation_shape(cfg, system), tuple(policy.observation_space.shape)
        if got != want:
            raise ModelFileError(f"{path}: trained on observations of shape {got}, but the {system} horizon env "
                                 f"has {want} (a model of another system?)")
    return policy


def restore_sac(model, path: str | Path) -> None:
    """Put the training state of ``path`` (:func:`save_sac` without ``actor_only``) into ``model``,
    a SAC of the same backend and sizes (built by :func:`make_sac`): actor, critics and targets,
    entropy coefficient, optimiser state, random keys (sbx) and step counters. The replay buffer
    is not saved: training continues from these networks with a fresh buffer."""
    path = Path(path)
    backend = _backend_of(model)
    tensors, header = _read_sac(path, backend)
    if header.get("contents") != "training state":
        raise ModelFileError(f"{path}: holds the actor only, not the training state (saved with actor_only)")
    if header["policy_kwargs"] != _policy_kwargs(model):
        raise ModelFileError(f"{path}: networks of sizes {header['policy_kwargs']}, the model has {_policy_kwargs(model)}")
    if backend == "sbx":
        import jax
        from flax.serialization import from_state_dict

        state = unflatten(header["training_state"], tensors, jax.numpy.asarray)
        model.policy.actor_state = from_state_dict(model.policy.actor_state, state["actor_state"])
        model.policy.qf_state = from_state_dict(model.policy.qf_state, state["qf_state"])
        model.ent_coef_state = from_state_dict(model.ent_coef_state, state["ent_coef_state"])
        model.key, model.policy.key, model.policy.noise_key = (state["keys"][k] for k in ("model", "policy", "noise"))
    else:
        import torch

        state = unflatten(header["training_state"], tensors, lambda a: torch.from_numpy(a.copy()))
        model.policy.load_state_dict(state["policy"], strict=True)
        model.actor.optimizer.load_state_dict(state["actor_optimizer"])
        model.critic.optimizer.load_state_dict(state["critic_optimizer"])
        with torch.no_grad():
            model.log_ent_coef.copy_(state["log_ent_coef"])
        if "ent_coef_optimizer" in state:
            model.ent_coef_optimizer.load_state_dict(state["ent_coef_optimizer"])
    model.num_timesteps, model._n_updates = header["counters"]["num_timesteps"], header["counters"]["n_updates"]


@dataclass
class SACHorizon:
    """A trained SAC policy (either backend), deterministic (``sigma = 0``) as in the paper's evaluation.

    Bound to its ``env`` (a :class:`~ahmpc.envs.horizon.HorizonEnv` with the learner's options)
    it acts as in training: the env maps the action (:meth:`HorizonEnv.action_horizon`) and
    between decisions (``learner.hold``) the last horizon is kept. ``normalizer`` (observation
    mean, variance, clip) is the running normalisation it was trained with, frozen.
    """

    model: Any  # a SAC model (stable_baselines3 or sbx) or its policy (load_sac): anything with predict
    horizon_max: int
    name: str = "RL"
    env: Any = None
    normalizer: Any = None

    def horizon(self, obs: np.ndarray) -> int:
        env = self.env
        if env is not None and not env.decides_now():
            return env.N_prev
        if self.normalizer is not None:
            mean, var, clip = self.normalizer
            obs = np.clip((obs - mean) / np.sqrt(var + 1e-8), -clip, clip).astype(np.float32)
        action, _ = self.model.predict(obs, deterministic=True)
        return action_to_horizon(action, self.horizon_max) if env is None else env.action_horizon(action)
