"""``ahmpc/CartPendulum-v0``: stabilise an inverted pendulum while tracking a cart position."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ahmpc.config import CartPendulumConfig
from ahmpc.envs.plant import PlantEnv
from ahmpc.logging.scene import C_GREY, C_PLANT, C_PRED, C_REF, Boxes, FrameDrawing, Lines, Scene, finite
from ahmpc.systems import cart_pendulum
from ahmpc.systems.numeric import NumericFunction


class CartPendulumEnv(PlantEnv):
    """Cart-pendulum of paper eq. (10) (docs/design.md §1.1).

    ## Description
    A pole (uniform rod, half length ``l``) on a cart on a finite track; the cart must
    follow a piecewise-constant position reference while the pole stays up.

    ## Action Space
    ``Box(-u_max, u_max, (1,))``: horizontal force on the cart (N).

    ## Observation Space
    ``[eta, v, beta, omega, eta_r, eta_r_next, steps_to_switch / period]``: the state, the
    current and the next reference value and the (normalised) steps to the switch.

    ## Rewards
    ``-l(x_t, u_t, eta_r_t)`` with ``l = E_kin - E_pot + w_p (eta - eta_r)^2 + w_u u^2``.

    ## Starting State
    Uniform in ``+-(init_eta, init_v, init_beta, init_omega)`` around upright rest.
    A new reference ``U(reference_low, reference_high)`` every ``reference_period`` steps;
    the last value holds beyond the episode (what the MPC sees near the end).

    ## Episode End
    Terminated when ``|eta| > eta_max`` or ``|beta| > beta_max`` (constraint violation);
    truncated after ``max_steps`` steps (the cost of the horizon policy needs ``t_max``,
    so the limit lives here rather than in a ``TimeLimit`` wrapper).

    ## Version History
    v0: this study.
    """

    def __init__(self, cfg: CartPendulumConfig, render_mode: str | None = None):
        super().__init__(cart_pendulum.model(cfg), cfg.plant_substeps, cfg.max_steps, render_mode)
        self.cfg = cfg
        self._parts = NumericFunction(cart_pendulum.cost_parts(cfg))
        self.n_references = -(-cfg.max_steps // cfg.reference_period)
        hi = np.array([np.inf] * 4 + [np.inf, np.inf, 1.0], dtype=np.float32)
        self.observation_space = gym.spaces.Box(-hi, hi, dtype=np.float32)

    def sample_episode(self, rng: np.random.Generator) -> dict[str, Any]:
        c = self.cfg
        half = np.array([c.init_eta, c.init_v, c.init_beta, c.init_omega])
        return {
            "x0": rng.uniform(-half, half),
            "references": rng.uniform(c.reference_low, c.reference_high, size=self.n_references),
        }

    def _start(self, episode: dict[str, Any]) -> np.ndarray:
        refs = np.asarray(episode["references"], dtype=float)
        if refs.ndim != 1 or refs.size < 1:
            raise ValueError("episode 'references' must be a non-empty list of reference values")
        self._refs = refs
        x0 = np.asarray(episode["x0"], dtype=float)
        if x0.shape != (4,):
            raise ValueError(f"episode 'x0' must have 4 entries, got shape {x0.shape}")
        return x0

    def reference(self, t: np.ndarray | int) -> np.ndarray:
        idx = np.minimum(np.asarray(t) // self.cfg.reference_period, self._refs.size - 1)
        return self._refs[idx]

    def stage_parameters(self, t: int, K: int) -> np.ndarray:
        return self.reference(np.arange(t, t + K)).reshape(K, 1)

    def events(self, x: np.ndarray) -> tuple[bool, bool]:
        violation = bool(abs(x[0]) > self.cfg.eta_max or abs(x[2]) > self.cfg.beta_max)
        return violation, False

    def observation(self) -> np.ndarray:
        period = self.cfg.reference_period
        steps_to_switch = period - self.t % period
        ref = self.reference(self.t)
        nxt = self.reference(self.t + steps_to_switch)
        return np.concatenate([self.x, [ref, nxt, steps_to_switch / period]]).astype(np.float32)

    def cost_parts(self, x: np.ndarray, u: np.ndarray, t: int) -> dict[str, float]:
        e, tr, inp = (float(v[0]) for v in self._parts(x, u, self.reference(t)))
        return {"cost_energy": e, "cost_tracking": tr, "cost_input": inp, "reference": float(self.reference(t))}

    # -------------------------------------------------------------- recording
    # The world drawing uses screen coordinates (rerun's 2D views are y-down): drawn
    # y = -height, so the upright pole points up. Heights are not physical data.
    def _pole(self, eta: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """Pole tips (n, 2) in screen coordinates; the pole is the rod of length ``2 l``."""
        two_l = 2 * self.cfg.l
        return np.c_[eta + two_l * np.sin(beta), -two_l * np.cos(beta)]

    def recording_scene(self) -> Scene:
        e = self.cfg.eta_max
        track = Lines([np.array([[-e, 0.0], [e, 0.0]]), np.array([[-e, 0.1], [-e, -0.1]]),
                       np.array([[e, 0.1], [e, -0.1]])], C_GREY, 0.005)
        legend = ("- blue: plant (cart, pole); orange: MPC prediction; green: reference.",
                  "- `world/*` is a drawing in screen coordinates (y = -height, so up is up).",
                  "- `mpc/prediction/*`: x axis = prediction index k.")
        return Scene(self.model.name, self.model.state_names, self.model.input_names, legend,
                     series={"plant/reference/eta_r": ("eta_r", C_REF)}, static={"world/track": track})

    def recording_frame(self, x: np.ndarray, x_pred: np.ndarray, P_stage: np.ndarray) -> FrameDrawing:
        ref = float(P_stage[0, 0])  # the reference at this step
        eta, beta = float(x[0]), float(x[2])
        drawing = {
            "world/reference": Lines([np.array([[ref, 0.15], [ref, -0.6]])], C_REF, 0.004),
            "world/cart": Boxes(np.array([[eta, 0.0]]), np.array([[0.1, 0.05]]), C_PLANT),
            "world/pole": Lines([np.vstack([[eta, 0.0], self._pole(np.array([eta]), np.array([beta]))])], C_PLANT, 0.012),
        }
        if finite(x_pred):
            k = np.arange(x_pred.shape[0], dtype=float)
            eta_p, beta_p = x_pred[:, 0], x_pred[:, 2]
            drawing["mpc/prediction/eta"] = Lines([np.c_[k, eta_p]], C_PRED, 0.01)
            drawing["mpc/prediction/beta"] = Lines([np.c_[k, beta_p]], C_PRED, 0.01)
            drawing["world/prediction/pole_tip"] = Lines([self._pole(eta_p, beta_p)], C_PRED, 0.005)
            drawing["world/prediction/cart"] = Lines([np.c_[eta_p, np.zeros_like(eta_p)]], C_PRED, 0.008)
        ref_pred = P_stage[:, 0]
        drawing["mpc/prediction/eta_r"] = Lines([np.c_[np.arange(ref_pred.size, dtype=float), ref_pred]], C_REF, 0.01)
        return FrameDrawing({"plant/reference/eta_r": ref}, drawing)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 2.5), dpi=80)
        eta, _, beta, _ = self.x
        ax.plot([-self.cfg.eta_max, self.cfg.eta_max], [0, 0], "k-", lw=1)
        ax.add_patch(plt.Rectangle((eta - 0.1, -0.05), 0.2, 0.1, color="tab:blue"))
        ax.plot([eta, eta + 2 * self.cfg.l * np.sin(beta)], [0, 2 * self.cfg.l * np.cos(beta)], "tab:orange", lw=3)
        ax.axvline(float(self.reference(self.t)), color="tab:green", ls="--")
        ax.set_xlim(-self.cfg.eta_max - 0.2, self.cfg.eta_max + 0.2)
        ax.set_ylim(-0.6, 0.6)
        ax.set_aspect("equal")
        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        plt.close(fig)
        return img
