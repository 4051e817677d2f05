"""A Gymnasium environment for any esorl plant (eq. (1)): :class:`PlantEnv`, ``esorl/Plant-v0``.

Observation: any of the output y = x_1 (``"y"``, what the ESO-based controller needs), the full
state x (``"x"``), the zero-dynamics state z (``"z"``) and the episode time t (``"t"``), joined in
that order (``observe="y"``, ``"x"``, ``"x,z"``, ``"x,z,t"``, ... or a tuple of the parts).
Action: by default normalised, a ∈ [-1, 1] and u = u_max a (``normalize_actions=False``: the
control u itself in [-u_max, u_max]); actions outside the space are clipped. Spaces are float32
by default (what Gymnasium's and most RL libraries' defaults expect; the plant is integrated in
float64 whatever the dtype, and ``dtype=np.float64`` gives float64 observations).

Reward: ``-∫ (Q(x) + R u²) dt`` over the step (≈ -(Q(x) + R u²) dt; the paper's running cost,
eq. (24), with the applied u). Between actions the plant is integrated by diffrax (Tsit5, adaptive)
with u held over ``dt``; the disturbance ω(t) follows the episode time. ``reset(seed=...)`` draws
x(0) uniformly from ``x0_box`` (or uses ``x0``).

Termination: when x leaves the box (default from :meth:`PlantEnv.from_toml`: the experiment's
set X, the grid's box), |z| exceeds ``z_bound``, or the integration fails; truncation after
``max_steps``. A terminating step also costs ``termination_penalty``: by default
(``"remaining"``) the cost of staying at the worst point of the box for the rest of the episode,
(max_steps - k) dt max_X Q, so that leaving X never pays better than staying in it (without a
penalty an episode that diverges early collects less negative reward than one that stays).

``u_max`` from an experiment (:meth:`PlantEnv.from_toml`) is twice the largest |u| over a grid
of X of the control that cancels the nominal drift and applies the LQR of the linearised nominal
model (CARE): u = (-f0(x) - K x)/g0(x) (eq. (2), (26)).

Registered with Gymnasium as ``"esorl/Plant-v0"`` when :mod:`esorl.gym` is imported:
``gymnasium.make("esorl/Plant-v0", experiment="examples/example1.toml", dt=0.05)``, or without
importing it first, ``gymnasium.make("esorl.gym:esorl/Plant-v0", experiment=...)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from esorl._base import validate as V
from esorl._base.export_cache import cached_jit
from esorl._config.load import load_experiment
from esorl._core.plant import Cost, Plant
from esorl._loops.sampled_loop import hold_plant
from esorl._studies.env_defaults import default_u_max as default_u_max
from esorl._studies.env_defaults import env_defaults, observe_parts
from esorl._studies.env_defaults import max_state_cost as max_state_cost

#: The Gymnasium id :func:`register` uses.
ENV_ID = "esorl/Plant-v0"


@cached_jit  # filter_jit, its trace kept by the export cache where it is on
def _advance(plant: Plant, cost: Cost, x, z, u, t, dt):
    """One step of the environment: the plant over [t, t + dt] with u held, and ∫ r(x, u) dt."""
    return hold_plant(plant, cost, x, z, jnp.zeros(()), u, u, t, dt, 1e-8, 1e-10, max_steps=4096)


class PlantEnv(gym.Env):
    """Gymnasium environment around an esorl :class:`~esorl.Plant` (see the module notes).

    Parameters
    ----------
    plant : Plant
        The true plant (eq. (1)).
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
    observe : str or tuple of str
        Parts of the observation among ``"y"``, ``"x"``, ``"z"``, ``"t"``.
    u_max : float
        The control's bound: u ∈ [-u_max, u_max].
    bound : float
        Termination when any |x_i| or |z_j| exceeds it (used when ``box`` is None).
    max_steps : int
        Truncation length of an episode.
    box : array_like, optional
        (n, 2) bounds of x: the episode terminates when x leaves it (the set X).
    z_bound : float, optional
        Termination when any |z_j| exceeds it (default ``bound``).
    normalize_actions : bool
        Actions a ∈ [-1, 1], u = u_max a (default); else u itself.
    termination_penalty : float or "remaining"
        Extra cost of a terminating step (see the module notes); ``0`` for none.
    dtype : numpy dtype
        dtype of the spaces and observations (float32 default, or float64).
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
        observe: Any = "y",
        u_max: float = 100.0,
        bound: float = 1e3,
        max_steps: int = 2000,
        *,
        box: Any = None,
        z_bound: float | None = None,
        normalize_actions: bool = True,
        termination_penalty: float | str = "remaining",
        dtype: Any = np.float32,
    ):
        self.plant = plant
        self.cost = cost
        self.dt = V.positive("dt", dt)
        n, p = plant.n, plant.p
        self.x0 = np.zeros(n) if x0 is None else V.vector("x0", x0, n)
        self.z0 = np.zeros(p) if z0 is None else V.vector("z0", z0, p)
        self.x0_box = None if x0_box is None else V.matrix("x0_box", x0_box, (n, 2))
        self.parts = observe_parts(observe)
        self.observe = ",".join(self.parts)
        self.u_max = V.positive("u_max", u_max)
        self.bound = V.positive("bound", bound)
        if box is None:
            self.box = np.tile([-self.bound, self.bound], (n, 1)).astype(float)
        else:
            self.box = V.matrix("box", box, (n, 2))
            if not np.all(self.box[:, 0] < self.box[:, 1]):
                raise V.fail("box", box, "rows [low, high] with low < high")
        self.z_bound = self.bound if z_bound is None else V.positive("z_bound", z_bound)
        self.max_steps = int(V.scalar("max_steps", max_steps, low=1, low_open=False, integer=True))
        self.normalize_actions = bool(normalize_actions)
        if isinstance(termination_penalty, str):
            if termination_penalty != "remaining":
                raise V.fail(
                    "termination_penalty", termination_penalty, "a number >= 0 or 'remaining'"
                )
            self._q_max: float | None = max_state_cost(cost, self.box)
            self.termination_penalty: float | str = "remaining"
        else:
            self._q_max = None
            self.termination_penalty = V.scalar(
                "termination_penalty", termination_penalty, low=0.0, low_open=False
            )
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise V.fail("dtype", dtype, "numpy.float32 or numpy.float64")
        a = 1.0 if self.normalize_actions else self.u_max
        hi_a = np.full(1, a, dtype=self.dtype)
        self.action_space = spaces.Box(-hi_a, hi_a, dtype=self.dtype)
        self._obs_lo, self._obs_hi = self._obs_bounds()
        self.observation_space = spaces.Box(self._obs_lo, self._obs_hi, dtype=self.dtype)
        self._x = self.x0.copy()
        self._z = self.z0.copy()
        self.t = 0.0
        self._k = 0

    def _obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo: list[float] = []
        hi: list[float] = []
        for part in self.parts:
            if part == "y":
                lo.append(self.box[0, 0])
                hi.append(self.box[0, 1])
            elif part == "x":
                lo += list(self.box[:, 0])
                hi += list(self.box[:, 1])
            elif part == "z":
                lo += [-self.z_bound] * self.plant.p
                hi += [self.z_bound] * self.plant.p
            else:
                lo.append(0.0)
                hi.append(self.max_steps * self.dt)
        return np.asarray(lo, dtype=self.dtype), np.asarray(hi, dtype=self.dtype)

    @classmethod
    def from_toml(cls, source: str | Path | dict[str, Any], **kw: Any) -> PlantEnv:
        """The plant, cost and initial state of an experiment file; ``dt`` from ``[loop]``.

        Defaults from the experiment (:func:`esorl._studies.env_defaults.env_defaults`, shared
        with the gymnax environment): ``box`` = the set X (``[learning] grid.box``), ``z_bound``
        its bound on z, ``u_max`` from X (:func:`default_u_max`), ``max_steps`` =
        t_final / dt. Any keyword of :class:`PlantEnv` overrides them.
        """
        exp = load_experiment(source)
        return cls(exp.plant, exp.controller.learner.cost, **env_defaults(exp, kw))

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The plant state (x, z)."""
        return self._x.copy(), self._z.copy()

    def _obs(self) -> np.ndarray:
        vals: list[np.ndarray] = []
        for part in self.parts:
            if part == "y":
                vals.append(self._x[:1])
            elif part == "x":
                vals.append(self._x)
            elif part == "z":
                vals.append(self._z)
            else:
                vals.append(np.array([self.t]))
        obs = np.concatenate(vals) if vals else np.zeros(0)
        lo, hi = self._obs_lo, self._obs_hi
        return np.clip(obs, lo, hi).astype(self.dtype)

    def _inside(self, x: np.ndarray, z: np.ndarray) -> bool:
        in_box = bool(np.all(x >= self.box[:, 0]) and np.all(x <= self.box[:, 1]))
        return in_box and bool(np.abs(z).max(initial=0.0) <= self.z_bound)

    def _penalty(self) -> float:
        if self._q_max is None:
            assert isinstance(self.termination_penalty, float)
            return self.termination_penalty
        return (self.max_steps - self._k) * self.dt * self._q_max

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
        a = np.asarray(action, dtype=float).reshape(-1)[0]
        scale = self.u_max if self.normalize_actions else 1.0
        u = float(np.clip(a * scale, -self.u_max, self.u_max))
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
        terminated = (not finite) or not self._inside(x, z)
        if finite:
            self._x, self._z = x, z
        self.t += self.dt
        self._k += 1
        step_cost = float(cost) if finite else self.dt * max_state_cost(self.cost, self.box)
        reward = -step_cost - (self._penalty() if terminated else 0.0)
        truncated = self._k >= self.max_steps and not terminated
        info = {"x": self._x.copy(), "z": self._z.copy(), "t": self.t, "u": u}
        return self._obs(), reward, terminated, truncated, info


def make_env(experiment: str | Path | dict[str, Any], **kw: Any) -> PlantEnv:
    """The entry point of ``gymnasium.make("esorl/Plant-v0", experiment=..., **kw)``."""
    return PlantEnv.from_toml(experiment, **kw)


def register(env_id: str = ENV_ID) -> None:
    """Register :func:`make_env` with Gymnasium under ``env_id`` (once; again is a no-op)."""
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=f"{__name__}:make_env", disable_env_checker=False)
