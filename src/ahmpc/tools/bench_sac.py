"""Benchmark of one SAC gradient step per backend: ``python -m ahmpc.tools.bench_sac``.

Times ``model.train(gradient_steps=1, batch_size)`` (replay-buffer sample, critic,
actor and entropy-coefficient updates, target update: one gradient step of training) at the
paper's settings from ``params.yaml`` ``sac`` (actor ``policy_layers``, two critics
``critic_layers``, ``batch_size``, ``learning_rate``, ``tau``, ``gamma``, ``ent_coef="auto"``)
on the horizon env's observation and action sizes of every system, one thread. Every
candidate is built by :func:`ahmpc.agents.sac.make_sac` (the study's own constructor), its
replay buffer is filled with the same ``--fill`` random transitions, and it is warmed up
(sbx jit-compiles, ``torch.compile`` traces on first use) before the clock starts.

Candidates, measured side by side in one process and **interleaved**: rounds of
``--steps-per-round`` timed steps, every candidate in every round, in a rotating order, so a
change of machine load hits all of them alike.

* ``sb3``: stable-baselines3 SAC (torch), as the study trains today.
* ``sb3_fused_adam``: the same with torch's fused CPU Adam (``optimizer_kwargs={"fused": True}``).
* ``sb3_foreach_adam``: the same with the multi-tensor Adam (``foreach=True``).
* ``sb3_compile``: the actor's and critics' MLPs wrapped in ``torch.compile`` (inductor).
* ``sbx``: sbx-rl's SAC (JAX/flax; SB3's algorithm and API, one jitted update).

Also timed (same interleaving): ``predict`` of one observation, deterministic, which the
training loop calls once per environment step and the evaluation once per MPC step.

Output: a table on stdout and ``reports/bench/<machine kind>/sac.json`` (:mod:`ahmpc.tools.machine_kind`)::

    {"machine": {..., "loadavg_before", "loadavg_after", "uptime"}, "versions": {...},
     "settings": {...}, "rows": [{"system", "candidate", "what", "n", "median_ms",
     "p10_ms", "p90_ms", "ratio_to_sb3"}], "errors": {candidate: message}}

``ratio_to_sb3`` is the sb3 median over the candidate's median (> 1: faster) of the same
system and ``what``. The machine may be shared: read ratios, not absolute times.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from ahmpc.agents.sac import horizon_observation_shape, make_sac, pin_jax_threads, sac_seed
from ahmpc.config import SYSTEMS, Config, load_config
from ahmpc.tools.bench import machine_info
from ahmpc.tools.machine_kind import default_path

CANDIDATES = ("sb3", "sb3_fused_adam", "sb3_foreach_adam", "sb3_compile", "sbx")
DEFAULT_FILL = 10_000
DEFAULT_ROUNDS = 20
DEFAULT_STEPS_PER_ROUND = 25
WARMUP_STEPS = 30


class SpacesOnly(gym.Env):
    """An env with the horizon env's spaces and nothing else: the benchmark never steps it
    (the replay buffer is filled directly), so no MPC is built."""

    def __init__(self, observation_space: gym.spaces.Box, action_space: gym.spaces.Box):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):  # pragma: no cover - never called
        raise RuntimeError("SpacesOnly is not meant to be stepped")


def horizon_spaces(cfg: Config, system: str) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """Spaces of the horizon env's sizes (SAC uses the observation space's shape only)."""
    shape = horizon_observation_shape(cfg, system)
    return gym.spaces.Box(-np.inf, np.inf, shape, np.float32), gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def _fill(model, n: int, rng: np.random.Generator) -> None:
    """``n`` random transitions (standard-normal observations, uniform actions) into the buffer."""
    obs_dim = model.observation_space.shape[0]
    obs = rng.standard_normal((n + 1, obs_dim)).astype(np.float32)
    actions = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    rewards = -rng.uniform(0, 1, n).astype(np.float32)
    dones = rng.uniform(size=n) < 0.01
    for k in range(n):
        model.replay_buffer.add(obs[k:k + 1], obs[k + 1:k + 2], actions[k:k + 1], rewards[k:k + 1],
                                dones[k:k + 1], [{}])


def _compile_torch(model) -> None:
    """Wrap the MLPs the SB3 update runs (actor trunk and heads, both critics and their targets)."""
    import torch

    # every wrapped module shares nn.Sequential/nn.Linear code, so each one (and each batch
    # size: training batch, one observation in predict) is a recompile of the same frame
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
    actor = model.policy.actor
    actor.latent_pi = torch.compile(actor.latent_pi)
    actor.mu = torch.compile(actor.mu)
    actor.log_std = torch.compile(actor.log_std)
    for critic in (model.policy.critic, model.policy.critic_target):
        for i, q in enumerate(critic.q_networks):
            critic.q_networks[i] = torch.compile(q)


def build(cfg: Config, system: str, candidate: str, fill: int) -> Any:
    """The candidate's SAC model with a filled replay buffer, ready for ``train``."""
    obs_space, act_space = horizon_spaces(cfg, system)
    backend = "sbx" if candidate == "sbx" else "sb3"
    optimizer_kwargs = {"sb3_fused_adam": {"fused": True}, "sb3_foreach_adam": {"foreach": True}}.get(candidate)
    model = make_sac(cfg, SpacesOnly(obs_space, act_space), cfg.sac.seeds[0], system, backend=backend,
                     optimizer_kwargs=optimizer_kwargs)
    if candidate == "sb3_compile":
        _compile_torch(model)
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))  # train() records losses; no output, no log folder
    rng = np.random.default_rng(sac_seed(cfg.sac.seeds[0], system))  # the same transitions for every candidate
    _fill(model, fill, rng)
    return model


def _timed(fn: Callable[[], Any], n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for pkg in ("stable_baselines3", "torch", "sbx-rl", "jax", "jaxlib", "flax", "optax", "numpy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def run(cfg: Config, systems: tuple[str, ...] = SYSTEMS, candidates: tuple[str, ...] = CANDIDATES,
        fill: int = DEFAULT_FILL, rounds: int = DEFAULT_ROUNDS, steps_per_round: int = DEFAULT_STEPS_PER_ROUND,
        progress: bool = True) -> dict[str, Any]:
    import torch  # its threads: one, from ahmpc.pin_threads

    load_before, up_before = os.getloadavg(), _uptime()
    models, errors, build_s = {}, {}, {}
    batch = cfg.sac.batch_size
    for system in systems:
        for cand in candidates:
            t0 = time.perf_counter()
            try:
                m = build(cfg, system, cand, fill)
                m.train(gradient_steps=1, batch_size=batch)  # first use: jit / torch.compile
                for _ in range(WARMUP_STEPS):
                    m.train(gradient_steps=1, batch_size=batch)
                obs = np.zeros(m.observation_space.shape, np.float32)
                m.predict(obs, deterministic=True)
            except Exception as exc:  # noqa: BLE001 - a candidate that fails is reported, not fatal
                errors[cand] = f"{type(exc).__name__}: {exc}".splitlines()[0]
                continue
            models[system, cand] = m
            build_s[f"{system}/{cand}"] = time.perf_counter() - t0
            if progress:
                print(f"[bench_sac] {system} {cand}: built and warmed up in {build_s[f'{system}/{cand}']:.1f} s", flush=True)
    samples: dict[tuple[str, str, str], list[float]] = {k + (w,): [] for k in models for w in ("train", "predict")}
    keys = list(models)
    for r in range(rounds):
        order = keys[r % len(keys):] + keys[:r % len(keys)]  # rotate who goes first
        for key in order:
            m = models[key]
            obs = np.zeros(m.observation_space.shape, np.float32)
            samples[key + ("train",)] += _timed(lambda: m.train(gradient_steps=1, batch_size=batch), steps_per_round)
            samples[key + ("predict",)] += _timed(lambda: m.predict(obs, deterministic=True), steps_per_round)
        if progress:
            print(f"[bench_sac] round {r + 1}/{rounds}", flush=True)
    rows = []
    for (system, cand, what), t in samples.items():
        a = np.asarray(t)
        rows.append({"system": system, "candidate": cand, "what": what, "n": int(a.size),
                     "median_ms": float(np.median(a)), "p10_ms": float(np.percentile(a, 10)),
                     "p90_ms": float(np.percentile(a, 90))})
    ref = {(r["system"], r["what"]): r["median_ms"] for r in rows if r["candidate"] == "sb3"}
    for r in rows:
        base = ref.get((r["system"], r["what"]))
        r["ratio_to_sb3"] = None if base is None else base / r["median_ms"]
    machine = machine_info() | {"loadavg_before": load_before, "loadavg_after": os.getloadavg(),
                                "uptime_before": up_before, "uptime_after": _uptime(),
                                "torch_threads": torch.get_num_threads(), "xla_flags": os.environ.get("XLA_FLAGS")}
    settings = {"systems": list(systems), "candidates": list(candidates), "fill": fill, "rounds": rounds,
                "steps_per_round": steps_per_round, "warmup_steps": WARMUP_STEPS, "batch_size": batch,
                "policy_layers": list(cfg.sac.policy_layers), "critic_layers": list(cfg.sac.critic_layers),
                "learning_rate": cfg.sac.learning_rate, "tau": cfg.sac.tau, "gamma": cfg.sac.gamma,
                "seed": cfg.sac.seeds[0]}
    return {"machine": machine, "versions": versions(), "settings": settings, "build_and_warmup_s": build_s,
            "rows": rows, "errors": errors}


def table(result: dict[str, Any]) -> str:
    lines = [f"{'system':<20} {'candidate':<17} {'what':<8} {'median ms':>9} {'p10':>7} {'p90':>7} {'x sb3':>6}"]
    for r in sorted(result["rows"], key=lambda r: (r["system"], r["what"] != "train", r["candidate"])):
        ratio = "" if r["ratio_to_sb3"] is None else f"{r['ratio_to_sb3']:.2f}"
        lines.append(f"{r['system']:<20} {r['candidate']:<17} {r['what']:<8} {r['median_ms']:>9.2f} "
                     f"{r['p10_ms']:>7.2f} {r['p90_ms']:>7.2f} {ratio:>6}")
    for cand, msg in result["errors"].items():
        lines.append(f"{cand}: failed: {msg}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m ahmpc.tools.bench_sac", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="JSON output file (default: reports/bench/<machine kind>/sac.json)")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"), help="params file (its sac section)")
    ap.add_argument("--systems", nargs="+", choices=SYSTEMS, default=list(SYSTEMS), help="systems (observation sizes)")
    ap.add_argument("--candidates", nargs="+", choices=CANDIDATES, default=list(CANDIDATES), help="what to time")
    ap.add_argument("--fill", type=int, default=DEFAULT_FILL, help="transitions in the replay buffer")
    ap.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS, help="interleaved rounds")
    ap.add_argument("--steps-per-round", type=int, default=DEFAULT_STEPS_PER_ROUND, help="timed steps per candidate and round")
    args = ap.parse_args(argv)
    if args.fill < 1 or args.rounds < 1 or args.steps_per_round < 1:
        ap.error("--fill, --rounds and --steps-per-round must be >= 1")
    pin_jax_threads()
    cfg = load_config(args.params)
    if args.fill < cfg.sac.batch_size:
        ap.error(f"--fill {args.fill} is smaller than sac.batch_size {cfg.sac.batch_size} of {args.params}")
    result = run(cfg, tuple(args.systems), tuple(args.candidates), args.fill, args.rounds, args.steps_per_round)
    print(table(result))
    print(result["machine"]["uptime_after"])
    args.out = args.out or default_path("sac")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
