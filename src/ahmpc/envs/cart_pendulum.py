"""``ahmpc/CartPendulum-v0``: stabilise an inverted pendulum while tracking a cart position."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ahmpc.config import CartPendulumConfig
from ahmpc.envs.plant import PlantEnv
from ahmpc.systems import cart_pendulum


class CartPendulumEnv(PlantEnv):
    """Cart-pendulum of paper eq. (10) (SPEC 1.1).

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
        self._parts = cart_pendulum.cost_parts(cfg)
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
        e, tr, inp = (float(v) for v in self._parts(x, u, self.reference(t)))
        return {"cost_energy": e, "cost_tracking": tr, "cost_input": inp, "reference": float(self.reference(t))}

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
