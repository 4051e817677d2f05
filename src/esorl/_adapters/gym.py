"""A Gymnasium environment for any esorl plant (eq. 1): :class:`PlantEnv`.

Observation: the output y = x_1 (``observe="y"``, what the ESO-based controller needs) or the full
state x (``observe="x"``). Action: the control u (a 1-vector, clipped to the action space). Reward:
``-∫ (Q(x) + R u²) dt`` over the step (≈ -(Q(x) + R u²) dt; the paper's running cost,
eq. 24, with the applied u). Between actions the
plant is integrated by diffrax (Tsit5, adaptive) with u held over ``dt``; the disturbance ω(t)
follows the episode time. ``reset(seed=...)`` draws x(0) uniformly from ``x0_box`` (or uses ``x0``).
An episode terminates when |x| leaves ``bound`` and is truncated after ``max_steps``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import equinox as eqx
import gymnasium as gym
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from esorl._base import validate as V
from esorl._config.load import load_experiment
from esorl._core.plant import Cost, Plant
from esorl._loops.sampled_loop import hold_plant


@eqx.filter_jit
def _advance(plant: Plant, cost: Cost, x, z, u, t, dt):
    """One step of the environment: the plant over [t, t + dt] with u held, and ∫ r(x, u) dt."""
    return hold_plant(plant, cost, x, z, jnp.zeros(()), u, u, t, dt, 1e-8, 1e-10, max_steps=4096)


class PlantEnv(gym.Env):
    """Gymnasium environment around an esorl :class:`~esorl.Plant`.

    Parameters
    ----------
    plant : Plant
        The true plant (eq. 1).
    cost : Cost
        Q(x), R of the reward.
    dt : float
        Time per environment step (the sample time).
    x0 : array_like, optional
        Fixed initial state (default: zeros) when ``x0_box`` is not given.
    z0 : array_like, optional
        Initial zero-dynamics state (default zeros).
    x0_box : array_like, optional
        (n, 2) bounds: reset draws x(0) uniformly inside.
    observe : {"y", "x"}
        Observation: the output y = x_1 or the full state x.
    u_max : float
        Action space [-u_max, u_max].
    bound : float
        Termination when any |x_i| or |z_j| exceeds it; also the observation-space bound.
    max_steps : int
        Truncation length of an episode.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        plant: Plant,
        cost: Cost,
        dt: float = 0.01,
        x0: Any = None,
        z0: Any = None,
        x0_box: Any = None,
        observe: str = "y",
        u_max: float = 100.0,
        bound: float = 1e3,
        max_steps: int = 2000,
    ):
        self.plant = plant
        self.cost = cost
        self.dt = V.positive("dt", dt)
        n, p = plant.n, plant.p
        self.x0 = np.zeros(n) if x0 is None else V.vector("x0", x0, n)
        self.z0 = np.zeros(p) if z0 is None else V.vector("z0", z0, p)
        self.x0_box = None if x0_box is None else V.matrix("x0_box", x0_box, (n, 2))
        if observe not in ("y", "x"):
            raise V.fail("observe", observe, "'y' (the output) or 'x' (the full state)")
        self.observe = observe
        self.u_max = V.positive("u_max", u_max)
        self.bound = V.positive("bound", bound)
        self.max_steps = int(V.scalar("max_steps", max_steps, low=1, low_open=False, integer=True))
        self.action_space = spaces.Box(-self.u_max, self.u_max, shape=(1,), dtype=np.float64)
        m = 1 if observe == "y" else n
        b = self.bound
        self.observation_space = spaces.Box(-b, b, shape=(m,), dtype=np.float64)
        self._x = self.x0.copy()
        self._z = self.z0.copy()
        self.t = 0.0
        self._k = 0

    @classmethod
    def from_toml(cls, source: str | Path | dict[str, Any], **kw: Any) -> PlantEnv:
        """The plant, cost and initial state of an experiment file; ``dt`` from ``[loop]``."""
        exp = load_experiment(source)
        h = exp.loop.sample_time
        kw.setdefault("dt", h if h is not None else 0.01)
        kw.setdefault("x0", exp.x0)
        kw.setdefault("z0", exp.z0)
        return cls(exp.plant, exp.controller.learner.cost, **kw)

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The plant state (x, z)."""
        return self._x.copy(), self._z.copy()

    def _obs(self) -> np.ndarray:
        x = self._x[:1] if self.observe == "y" else self._x
        return np.clip(x, -self.bound, self.bound).astype(np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.x0_box is not None:
            lo, hi = self.x0_box[:, 0], self.x0_box[:, 1]
            self._x = self.np_random.uniform(lo, hi)
        else:
            self._x = self.x0.copy()
        self._z = self.z0.copy()
        self.t = 0.0
        self._k = 0
        return self._obs(), {"x": self._x.copy(), "z": self._z.copy(), "t": self.t}

    def step(self, action: Any):
        u = float(np.clip(np.asarray(action, dtype=float).reshape(-1)[0], -self.u_max, self.u_max))
        x, z, cost, ok = _advance(
            self.plant,
            self.cost,
            jnp.asarray(self._x),
            jnp.asarray(self._z),
            jnp.asarray(u),
            jnp.asarray(self.t),
            jnp.asarray(self.dt),
        )
        x, z = np.asarray(x, dtype=float), np.asarray(z, dtype=float)
        finite = bool(ok) and np.isfinite(x).all() and np.isfinite(z).all()
        terminated = (not finite) or bool(
            np.abs(x).max(initial=0) > self.bound or np.abs(z).max(initial=0) > self.bound
        )
        if finite:
            self._x, self._z = x, z
        self.t += self.dt
        self._k += 1
        reward = -float(cost) if finite else -1e6
        truncated = self._k >= self.max_steps and not terminated
        info = {"x": self._x.copy(), "z": self._z.copy(), "t": self.t, "u": u}
        return self._obs(), reward, terminated, truncated, info
