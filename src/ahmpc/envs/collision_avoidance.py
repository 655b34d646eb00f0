"""``ahmpc/CollisionAvoidance-v0``: a unicycle tracks a line among uncertain obstacles."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ahmpc.config import CollisionAvoidanceConfig
from ahmpc.envs.plant import PlantEnv
from ahmpc.logging.scene import (C_GOAL, C_PLANT, C_PRED, C_PROJ_OBS, C_REF, C_TRUE_OBS, Arrows, Circles, FrameDrawing,
                                 Lines, Points, Scene, finite)
from ahmpc.systems import collision_avoidance
from ahmpc.systems.collision_avoidance import pack_stage_parameters, unpack_stage_parameters

OBS_SCALE = 0.1  # 1/m: positions in the observation are given in units of 10 m


class CollisionAvoidanceEnv(PlantEnv):
    """Unicycle collision avoidance (paper 4.2, docs/design.md §1.2).

    ## Description
    From the origin (heading 0) the vehicle follows a straight reference at ``ref_step``
    metres per step towards a goal, around ``n_obstacles`` discs. The MPC sees
    *projected* obstacles whose error grows with the distance to the vehicle and with
    the prediction step ``k``: ``true + b * min(d / bias_distance_scale, 1) * k / (N_max - 1)``.

    ## Action Space
    ``[u_s, u_w]`` in ``[0, us_max] x [-uw_max, uw_max]`` (m/s, rad/s).

    ## Observation Space
    ``[cos theta, sin theta, tau_t - p, goal - p, (o_j - p, r_j) per obstacle]`` with
    positions scaled by 0.1/m; obstacles as projected for prediction step 1.

    ## Rewards
    ``-||p_t - tau_t||^2``.

    ## Starting State
    Origin, heading 0. Reference heading ``U(-max, max)``, length ``randint`` steps;
    obstacle radii ``U(r_min, r_max)``, centres on the path (clear of start and goal)
    plus an offset uniform in a disc of radius ``r``; sensor bias per obstacle
    ``(+-U(b_xy), +-U(b_xy), +-U(b_r))``, once per episode (``bias_mode: episode``)
    or redrawn every step (``bias_mode: step``).

    ## Episode End
    Terminated on collision with a *true* obstacle (``dist <= r``, a constraint
    violation) or at the goal (within ``goal_tolerance``); truncated after ``max_steps``.
    The authors' code compared the distance to the centre with 0, so collisions never
    ended an episode; fixed here.

    ## Version History
    v0: this study.
    """

    def __init__(self, cfg: CollisionAvoidanceConfig, horizon_max: int, render_mode: str | None = None):
        super().__init__(collision_avoidance.model(cfg), cfg.plant_substeps, cfg.max_steps, render_mode)
        self.cfg = cfg
        self.horizon_max = horizon_max
        n_obs_dim = 6 + 3 * cfg.n_obstacles
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n_obs_dim,), dtype=np.float32)

    # ---------------------------------------------------------------- episodes
    def sample_episode(self, rng: np.random.Generator) -> dict[str, Any]:
        c = self.cfg
        heading = np.deg2rad(rng.uniform(-c.ref_heading_max_deg, c.ref_heading_max_deg))
        length = int(rng.integers(c.ref_length_min, c.ref_length_max + 1))
        path = self._path(heading, length)
        goal = path[-1]
        obstacles = np.zeros((c.n_obstacles, 3))
        for j in range(c.n_obstacles):
            r = rng.uniform(c.obstacle_radius_min, c.obstacle_radius_max)
            clear = (np.linalg.norm(path, axis=1) > c.obstacle_clearance * r) & (
                np.linalg.norm(path - goal, axis=1) > c.obstacle_clearance * r)
            candidates = np.flatnonzero(clear)
            if candidates.size == 0:
                raise ValueError("no reference point is clear of start and goal; reduce obstacle_clearance")
            centre = path[rng.choice(candidates)]
            rho, phi = r * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)  # uniform in the disc
            obstacles[j] = [centre[0] + rho * np.cos(phi), centre[1] + rho * np.sin(phi), r]
        n_draws = c.max_steps if c.bias_mode == "step" else 1
        mag = np.stack([
            rng.uniform(c.bias_xy_min, c.bias_xy_max, (n_draws, c.n_obstacles)),
            rng.uniform(c.bias_xy_min, c.bias_xy_max, (n_draws, c.n_obstacles)),
            rng.uniform(c.bias_r_min, c.bias_r_max, (n_draws, c.n_obstacles)),
        ], axis=-1)
        sign = rng.choice([-1.0, 1.0], size=mag.shape)
        bias = np.broadcast_to(mag * sign, (c.max_steps, c.n_obstacles, 3)).copy()
        return {"heading": float(heading), "length": length, "obstacles": obstacles, "bias": bias}

    def _path(self, heading: float, length: int) -> np.ndarray:
        """Reference points ``tau_j``, ``j = 0..length``: one per step, then the goal."""
        s = self.cfg.ref_step * np.arange(length + 1)
        return np.stack([s * np.cos(heading), s * np.sin(heading)], axis=1)

    def _start(self, episode: dict[str, Any]) -> np.ndarray:
        self.path = self._path(float(episode["heading"]), int(episode["length"]))
        self.goal = self.path[-1]
        c = self.cfg
        self.obstacles = self._episode_array(episode, "obstacles", (c.n_obstacles, 3))
        self.bias = self._episode_array(episode, "bias", (c.max_steps, c.n_obstacles, 3))
        return np.zeros(3)

    @staticmethod
    def _episode_array(episode: dict[str, Any], key: str, shape: tuple[int, ...]) -> np.ndarray:
        a = np.asarray(episode[key], dtype=float)
        if a.size != int(np.prod(shape)):
            raise ValueError(f"episode {key!r} has shape {a.shape}, expected {shape} (collision_avoidance.max_steps, "
                             f"n_obstacles): the episode was drawn with other parameters")
        return a.reshape(shape)

    # -------------------------------------------------------------- parameters
    def projected_obstacles(self, K: int, t: int | None = None, pos: np.ndarray | None = None) -> np.ndarray:
        """Obstacles as the MPC sees them at prediction steps ``k = 0..K-1`` (K, n, 3)."""
        t = self.t if t is None else t
        pos = self.x[:2] if pos is None else pos
        d = np.linalg.norm(self.obstacles[:, :2] - pos, axis=1)
        growth = np.minimum(d / self.cfg.bias_distance_scale, 1.0)  # (n,)
        b = self.bias[min(t, self.cfg.max_steps - 1)]  # (n, 3)
        k = np.arange(K) / (self.horizon_max - 1)
        return self.obstacles[None] + k[:, None, None] * (b * growth[:, None])[None]

    def reference_points(self, t: int, K: int) -> np.ndarray:
        return self.path[np.minimum(np.arange(t, t + K), len(self.path) - 1)]

    def stage_parameters(self, t: int, K: int) -> np.ndarray:
        return pack_stage_parameters(self.reference_points(t, K), self.goal, self.projected_obstacles(K, t))

    def events(self, x: np.ndarray) -> tuple[bool, bool]:
        dist = np.linalg.norm(self.obstacles[:, :2] - x[:2], axis=1)
        violation = bool(np.any(dist <= self.obstacles[:, 2]))
        goal = bool(np.linalg.norm(x[:2] - self.goal) <= self.cfg.goal_tolerance)
        return violation, goal and not violation

    def observation(self) -> np.ndarray:
        p, th = self.x[:2], self.x[2]
        obs = self.projected_obstacles(2)[1]
        rel = np.concatenate([(obs[:, :2] - p) * OBS_SCALE, obs[:, 2:3]], axis=1).ravel()
        tau = self.reference_points(self.t, 1)[0]
        return np.concatenate([[np.cos(th), np.sin(th)], (tau - p) * OBS_SCALE, (self.goal - p) * OBS_SCALE, rel]).astype(np.float32)

    def cost_parts(self, x: np.ndarray, u: np.ndarray, t: int) -> dict[str, float]:
        return {"cost_tracking": self.stage_cost(x, u, t)}

    def diagnostics(self, x_next: np.ndarray) -> dict[str, float]:
        dist = np.linalg.norm(self.obstacles[:, :2] - x_next[:2], axis=1) - self.obstacles[:, 2]
        return {"clearance": float(dist.min()) if dist.size else np.inf,
                "goal_distance": float(np.linalg.norm(x_next[:2] - self.goal))}

    # -------------------------------------------------------------- recording
    def recording_scene(self) -> Scene:
        o = self.obstacles
        static = {
            "world/obstacles/true": Circles(o[:, :2], o[:, 2], C_TRUE_OBS, [f"obstacle {i}" for i in range(len(o))]),
            "world/reference_path": Lines([self.path], C_REF, 0.03),
            "world/goal": Points(self.goal[None], C_GOAL, 0.2, ["goal"]),
        }
        legend = ("- red: true obstacles; purple: obstacles as projected at the last prediction step;",
                  "  green: reference path / point; gold: goal; blue: vehicle and trail; orange: prediction.",
                  "- 2D views are y-down: the map is shown mirrored.")
        return Scene(self.model.name, self.model.state_names, self.model.input_names, legend, static=static)

    def recording_frame(self, x: np.ndarray, x_pred: np.ndarray, P_stage: np.ndarray) -> FrameDrawing:
        pos = np.asarray(x[:2], dtype=float)
        trail = np.array([s[:2] for s in self.trajectory[:self.t]])  # the states up to the step's own
        if len(trail) < 2:
            trail = np.array([pos, pos])
        tau, _, projected = unpack_stage_parameters(P_stage, self.cfg.n_obstacles)
        last = projected[-1]
        drawing = {
            "world/vehicle": Points(pos[None], C_PLANT, 0.15),
            "world/vehicle/heading": Arrows(pos[None], 0.6 * np.array([[np.cos(x[2]), np.sin(x[2])]]), C_PLANT),
            "world/trail": Lines([trail], C_PLANT, 0.03),
            "world/reference_point": Points(tau[:1], C_REF, 0.1),
            "world/obstacles/projected": Circles(last[:, :2], last[:, 2], C_PROJ_OBS),
        }
        if finite(x_pred[:, :2]):
            drawing["world/prediction"] = Lines([x_pred[:, :2]], C_PRED, 0.04)
        if projected.shape[0] >= 2:
            drawing["world/obstacles/projection_drift"] = Lines(
                [projected[:, j, :2] for j in range(projected.shape[1])], C_PROJ_OBS, 0.02)
        return FrameDrawing({}, drawing)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 4), dpi=80)
        ax.plot(self.path[:, 0], self.path[:, 1], "--", color="tab:orange")
        for o in self.obstacles:
            ax.add_patch(plt.Circle(o[:2], o[2], color="grey"))
        for o in self.projected_obstacles(self.horizon_max)[-1]:
            ax.add_patch(plt.Circle(o[:2], o[2], fill=False, color="gold"))
        traj = np.array(self.trajectory)
        ax.plot(traj[:, 0], traj[:, 1], color="tab:blue")
        ax.set_aspect("equal")
        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        plt.close(fig)
        return img
