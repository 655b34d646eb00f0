"""Common machinery of the two plant environments.

A plant env integrates the system's own dynamics (:mod:`ahmpc.systems`) finely, owns
every random quantity of an episode (an *episode spec*: a dict of arrays that can be
stored and replayed exactly), and tells the MPC what it sees over a horizon
(:meth:`PlantEnv.mpc_parameters`). Actions are the plant input ``u``; the reward is the
negative stage cost.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ahmpc.logging.scene import FrameDrawing, Scene
from ahmpc.systems.base import SystemModel
from ahmpc.systems.numeric import NumericFunction


def spec_to_json(spec: dict[str, Any]) -> dict[str, Any]:
    """Episode spec with arrays as nested lists (for a JSON test-set file)."""
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in spec.items()}


def check_render_mode(render_mode: str | None, modes: list[str], env: str) -> str | None:
    """``render_mode`` if it is ``None`` or one of ``modes``, else a ``ValueError``."""
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"{env}: render_mode {render_mode!r} is not supported; expected None or one of {modes}")
    return render_mode


class PlantEnv(gym.Env):
    """Base class: subclasses define the episode distribution, parameters and events.

    Besides the Gymnasium interface a plant describes its own recording
    (:meth:`recording_scene`, :meth:`recording_frame`), so the rollout and the rerun
    writer need no knowledge of the system.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}
    model: SystemModel
    max_steps: int

    def __init__(self, model: SystemModel, substeps: int, max_steps: int, render_mode: str | None = None):
        self.model = model
        self.max_steps = max_steps
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"], type(self).__name__)
        # the plant's own evaluations on numbers, without a DM conversion per call (ahmpc.systems.numeric)
        self._F = NumericFunction(model.discrete(substeps))
        self._stage_cost = NumericFunction(model.stage_cost)
        self._z = NumericFunction(model.z)
        self.action_space = gym.spaces.Box(model.u_lb.astype(np.float32), model.u_ub.astype(np.float32), dtype=np.float32)
        self.x = np.zeros(model.nx)
        self.t = 0
        self.episode: dict[str, Any] = {}
        self.trajectory: list[np.ndarray] = []

    # -------------------------------------------------------------- to override
    def sample_episode(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw every random quantity of one episode."""
        raise NotImplementedError

    def _start(self, episode: dict[str, Any]) -> np.ndarray:
        """Install ``episode``; return the initial state."""
        raise NotImplementedError

    def stage_parameters(self, t: int, K: int) -> np.ndarray:
        """Stage parameters ``p_{t+k}``, ``k = 0..K-1``, as the MPC sees them now (K, np)."""
        raise NotImplementedError

    def events(self, x: np.ndarray) -> tuple[bool, bool]:
        """``(violation, goal_reached)`` at plant state ``x``."""
        raise NotImplementedError

    def observation(self) -> np.ndarray:
        raise NotImplementedError

    def recording_scene(self) -> Scene:
        """The static part of a recording of the current episode (names, legend, static drawing)."""
        return Scene(self.model.name, self.model.state_names, self.model.input_names)

    def recording_frame(self, x: np.ndarray, x_pred: np.ndarray, P_stage: np.ndarray) -> FrameDrawing:
        """What a recording draws for the step from state ``x`` (taken before the step) with the
        MPC's prediction ``x_pred`` (N+1, nx; NaN after a failed solve) and its stage
        parameters ``P_stage`` (N+1, np)."""
        return FrameDrawing()

    # ---------------------------------------------------------------- interface
    def mpc_parameters(self, N: int) -> np.ndarray:
        """What the MPC of horizon ``N`` sees now: rows ``k = 0..N``."""
        return self.stage_parameters(self.t, N + 1)

    def z(self, x: np.ndarray, t: int) -> np.ndarray:
        """Value-function input at state ``x`` and time ``t``."""
        return self._z(x, self.stage_parameters(t, 1)[0])[0]

    def stage_cost(self, x: np.ndarray, u: np.ndarray, t: int) -> float:
        return float(self._stage_cost(x, u, self.stage_parameters(t, 1)[0])[0][0])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"episode"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; the only option is 'episode'")
        episode = options.get("episode")
        if episode is None:
            episode = self.sample_episode(self.np_random)
        self.episode = {k: (np.array(v, dtype=float) if isinstance(v, (list, np.ndarray)) else v) for k, v in episode.items()}
        self.x = np.asarray(self._start(self.episode), dtype=float)
        self.t = 0
        self.trajectory = [self.x.copy()]
        # the episode spec stays in ``self.episode``: ``info["episode"]`` is the key
        # gymnasium's RecordEpisodeStatistics writes its statistics to
        return self.observation(), {"x": self.x.copy()}

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=float).reshape(self.model.nu), self.model.u_lb, self.model.u_ub)
        x, t = self.x, self.t
        p_t = self.stage_parameters(t, 1)[0]
        label = float(self._stage_cost(x, u, p_t)[0][0])  # l(x_t, u_t, p_t): the value-function label
        x_next = self._F(x, u)[0]
        violation, goal = self.events(x_next)
        self.x, self.t = x_next, t + 1
        self.trajectory.append(x_next.copy())
        terminated = violation or goal
        truncated = (not terminated) and self.t >= self.max_steps
        p_next = self.stage_parameters(self.t, 1)[0]
        info = {
            "x": x, "u": u, "x_next": x_next, "t": t,
            "stage_cost": label,
            # the horizon policy's performance cost R_P(s'): stage cost after the step
            "stage_cost_next": float(self._stage_cost(x_next, u, p_next)[0][0]),
            "violation": violation, "goal_reached": goal,
            "z": self._z(x, p_t)[0], "z_next": self._z(x_next, p_next)[0],
        }
        info.update(self.cost_parts(x, u, t))
        info.update(self.diagnostics(x_next))
        return self.observation(), -label, terminated, truncated, info

    def cost_parts(self, x: np.ndarray, u: np.ndarray, t: int) -> dict[str, float]:
        """Parts of the stage-cost label ``l(x_t, u_t, p_t)``."""
        return {}

    def diagnostics(self, x_next: np.ndarray) -> dict[str, float]:
        """Quantities of the state after the step (the one the episode end is judged on)."""
        return {}
