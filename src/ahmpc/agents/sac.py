"""The SAC horizon policy, for either backend: build, save, load, and act.

``sac.backend`` (``params.yaml``) picks the implementation of the same algorithm:

* ``sb3``: stable-baselines3's SAC (torch);
* ``sbx``: sbx-rl's SAC (JAX/flax), SB3's algorithm and API with a jitted update (measured
  by ``python -m ahmpc.tools.bench_sac``, ``docs/performance.md``); the study's backend, with
  which the committed records were made (``docs/design_choices.md``).

Both are built by :func:`make_sac` with the paper's settings (docs/design.md §4) and the same seed
(:func:`sac_seed`), saved by :func:`save_sac` as a byte-reproducible ``model.zip`` and
loaded by :func:`load_sac`, which checks the backend and the observation size against the
system the caller expects. :class:`SACHorizon` puts either behind the ``HorizonPolicy``
interface (:mod:`ahmpc.agents`).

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

import contextlib
import copyreg
import io
import json
import os
import re
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args, get_type_hints

import numpy as np

from ahmpc.config import SACConfig
from ahmpc.errors import UserError
from ahmpc.envs.horizon import action_to_horizon
from ahmpc.seeding import seed_sequence

BACKENDS = get_args(get_type_hints(SACConfig)["backend"])  # ("sb3", "sbx"), as params.yaml allows
DEVICES = get_args(get_type_hints(SACConfig)["device"])  # ("auto", "cpu", "cuda")
# saved attributes that differ between identical runs (wall-clock times) and that loading
# does not need: SB3 sets ``start_time`` again when learning starts, and the episode-info
# buffers (Monitor's returns, lengths and elapsed times) only feed the training log
_VARYING_ATTRIBUTES = ("start_time", "ep_info_buffer", "ep_success_buffer")
# a fixed timestamp for every zip entry (the zip format's earliest date)
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
# SB3 writes a readable str() of every attribute of a pickled object next to the pickle
# (loading reads only the pickle); these strings print memory addresses and flax's
# process-wide module ids, which are masked
_PROCESS_STATE = [(re.compile(r" at 0x[0-9a-fA-F]+"), " at 0x..."), (re.compile(r"FlaxId\(\d+\)"), "FlaxId(...)")]
_SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


class ModelFileError(UserError, ValueError):
    """A ``model.zip`` that cannot serve the caller: the message names the file."""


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
             optimizer_kwargs: dict[str, Any] | None = None):
    """SAC with the paper's settings (docs/design.md §4); the rest are SB3's SAC-paper defaults.

    ``backend`` overrides ``cfg.sac.backend`` (the benchmark builds both);
    ``optimizer_kwargs`` go to the SB3 policy's Adam (benchmark candidates only).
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
        batch_size=s.batch_size, tau=s.tau, gamma=s.gamma, train_freq=1, gradient_steps=1,
        ent_coef="auto", seed=sac_seed(seed, system), device=device if backend == "sb3" else "cpu", verbose=0,
        policy_kwargs=policy_kwargs,
    )


@contextlib.contextmanager
def _reproducible_pickles(model) -> Iterator[None]:
    """While saving: no process-dependent state in the pickled objects.

    * sbx pickles its flax modules whole, and each carries a ``FlaxId`` from a process-wide
      counter (how many modules the process made before); they are written renumbered
      ``-1, -2, ...`` in order of first appearance (distinct within the file, and never equal
      to the positive ids of the loading process).
    * sbx's policy draws one observation from the observation space to size its networks,
      which seeds the space's RNG from the OS; the RNG (unused after that) is not saved.
    """
    spaces = [model.observation_space, getattr(model.policy, "observation_space", None)]
    spaces = [sp for sp in spaces if sp is not None and hasattr(sp, "_np_random")]
    rngs = [sp._np_random for sp in spaces]
    flax_id = None
    try:
        from flax.ids import FlaxId

        flax_id, renumbered = FlaxId, {}
        copyreg.pickle(FlaxId, lambda i: (FlaxId, (renumbered.setdefault(i.id, -1 - len(renumbered)),)))
    except ImportError:  # no flax: an SB3-only install
        pass
    try:
        for sp in spaces:
            sp._np_random = None
        yield
    finally:
        for sp, rng in zip(spaces, rngs):
            sp._np_random = rng
        if flax_id is not None:
            copyreg.dispatch_table.pop(flax_id, None)


def _mask_readable(data: bytes) -> bytes:
    """The ``data`` entry with the readable strings' process state masked (:data:`_PROCESS_STATE`)."""
    items = json.loads(data)
    for item in items.values():
        if isinstance(item, dict) and ":serialized:" in item:
            for k, v in item.items():
                if k not in (":serialized:", ":type:") and isinstance(v, str):
                    for pattern, repl in _PROCESS_STATE:
                        v = pattern.sub(repl, v)
                    item[k] = v
    return json.dumps(items, indent=4).encode()  # SB3's own layout


def save_sac(model, path: str | Path) -> Path:
    """Save ``model`` as ``path`` (a zip), byte-identical for identical models.

    SB3's ``save`` writes wall-clock times (``start_time``, the episode-info buffers) and
    stamps every zip entry with the current time; here the times are left out, every entry
    gets one fixed date, the machine description (``system_info.txt``: OS, kernel build,
    GPU) is dropped and neither the pickles nor their readable strings carry process state
    (:func:`_reproducible_pickles`, :func:`_mask_readable`),
    so the file (and its DVC hash) changes only when the model does. The file appears
    atomically (written beside it, then renamed).
    """
    path = Path(path)
    buf = io.BytesIO()
    with _reproducible_pickles(model):
        model.save(buf, exclude=list(_VARYING_ATTRIBUTES))
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(buf) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as dst:
        for name in sorted(src.namelist()):
            if name == "system_info.txt":
                continue
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            blob = src.read(name)
            dst.writestr(info, _mask_readable(blob) if name == "data" else blob)
    os.replace(tmp, path)
    return path


def _saved_backend(path: Path) -> str:
    """Which library wrote ``path`` (from the policy class recorded in its ``data`` entry)."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (OSError, zipfile.BadZipFile, KeyError, ValueError) as exc:
        raise ModelFileError(f"{path}: not a SAC model.zip ({type(exc).__name__}: {exc})") from None
    policy = str(data.get("policy_class", {}).get(":type:", "")) + str(data.get("policy_class", {}).get("__module__", ""))
    return "sbx" if "sbx." in policy else "sb3"


def horizon_observation_shape(cfg, system: str) -> tuple[int, ...]:
    """The horizon env's observation shape (plant observation + last input) without building an MPC."""
    from ahmpc.envs import make_plant

    plant = make_plant(cfg, system)
    return (plant.observation_space.shape[0] + plant.model.nu,)


def load_sac(path: str | Path, backend: str, cfg=None, system: str | None = None):
    """Load a ``model.zip`` written by :func:`save_sac` with ``backend`` (``sb3`` or ``sbx``), on the CPU.

    With ``cfg`` and ``system`` the model's observation size is checked against that system's
    horizon env. Errors (missing or foreign file, other backend, other system) are one-line
    :class:`ModelFileError` messages naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    saved = _saved_backend(path)
    if saved != backend:
        raise ModelFileError(f"{path}: saved by the {saved} backend, but sac.backend is {backend}; "
                             f"set sac.backend: {saved} or retrain")
    if backend == "sbx":
        resolve_device("sbx", "cpu")
    try:
        model = _sac_class(backend).load(path, device="cpu")
    except Exception as exc:  # a damaged archive: torch's, zipfile's or pickle's error, many lines of them
        first = (str(exc).strip().splitlines() or [""])[0][:120]
        raise ModelFileError(f"{path}: not a loadable {backend} model ({type(exc).__name__}: {first}); "
                             "retrain it (`dvc repro train_horizon_policy`)") from None
    if cfg is not None and system is not None:
        want, got = horizon_observation_shape(cfg, system), tuple(model.observation_space.shape)
        if got != want:
            raise ModelFileError(f"{path}: trained on observations of shape {got}, but the {system} horizon env "
                                 f"has {want} (a model of another system?)")
    return model


@dataclass
class SACHorizon:
    """A trained SAC policy (either backend), deterministic (``sigma = 0``) as in the paper's evaluation."""

    model: Any  # stable_baselines3.SAC or sbx.SAC
    horizon_max: int
    name: str = "RL"

    def horizon(self, obs: np.ndarray) -> int:
        action, _ = self.model.predict(obs, deterministic=True)
        return action_to_horizon(action, self.horizon_max)
