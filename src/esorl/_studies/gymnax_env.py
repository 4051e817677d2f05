"""A pure-JAX, gymnax-style environment of an esorl plant (eq. (1)): :class:`PlantGymnaxEnv`.

The environment of the deep-RL peer of ``esorl compare`` (:mod:`esorl._studies.peers_rl`,
issue 14, 3b): a :class:`gymnax.environments.environment.Environment` (gymnax's public base class;
``reset(key, params)`` and ``step(key, state, action, params)``, jit-, vmap- and scan-able, with
gymnax's automatic reset), so that a JAX RL library (rejax) trains on the plant compiled, every
transition inside one XLA program.

It follows the Gymnasium environment :class:`esorl.gym.PlantEnv` (:mod:`esorl._adapters.gym`):
the same defaults from the experiment (:func:`esorl._studies.env_defaults.env_defaults`: dt,
x(0), z(0), the set X, the bound on z, u_max, the episode length), the same reward, action scaling,
termination and penalty:

* the true plant of the experiment (its f, g, zero dynamics and disturbance ω(t), eq. (1)), u held
  over the control period dt (zero-order hold) and integrated by ``substeps`` fixed steps of the
  classical Runge-Kutta 4 (the Gymnasium environment uses diffrax's adaptive Tsit5; on Example 1
  at dt = 20 ms and 4 sub-steps the two agree within 1e-7 over 10 steps, tests/test_peers_rl.py);
* action a ∈ [-1, 1] (clipped), u = u_max a;
* reward -∫ (Q(x) + R u²) dt over the step (eq. (24) with the applied u), integrated with the plant;
* termination when x leaves the box X, |z| exceeds ``z_bound`` or the step is not finite (the
  state then stays, the step costs dt max_X Q); a terminating step also costs the penalty, by
  default ``"remaining"``: (max_steps - k) dt max_X Q after step k, so that leaving X never pays
  better than staying in it; truncation after ``max_steps``;
* observation: any of ``"y"`` (the output x_1), ``"x"``, ``"z"``, ``"t"`` joined in that order,
  clipped to the observation space, float32 by default.

Which observation is fair: the ESO-based controller measures only y = x_1 (it estimates x and the
total disturbance with its observer, eq. (7)). A memoryless policy of y alone cannot stabilise a
plant of relative degree n >= 2 (it has no velocity), so the peer's default is ``observe="x"``:
the full state x, measured exactly, which favours the peer (as the NMPC peer, which also measures
x). ``observe="y"`` gives it esorl's information, and fails for that reason.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces
from jax import Array

from esorl._base import validate as V
from esorl._config.experiment import Experiment
from esorl._core.plant import Cost, Plant
from esorl._studies.env_defaults import env_defaults, max_state_cost, observe_parts


@struct.dataclass
class EnvState(environment.EnvState):
    """The plant's state: x, z, the time t (s) and, inherited, ``time``: the step k."""

    x: Array = None  # type: ignore[assignment]
    z: Array = None  # type: ignore[assignment]
    t: Array = None  # type: ignore[assignment]


@struct.dataclass
class EnvParams(environment.EnvParams):
    """The numbers of the environment (a pytree: they may be traced, batched or changed).

    ``max_steps_in_episode`` (inherited), ``dt``, ``u_max``, the reset box of x(0)
    (``x0_low`` = ``x0_high`` = x(0) when fixed), ``z0``, the box X (``box_low``, ``box_high``),
    ``z_bound``, ``q_max`` = max_X Q, and the penalty of a terminating step k:
    ``penalty + penalty_rate (max_steps - k)``.
    """

    dt: Array = None  # type: ignore[assignment]
    u_max: Array = None  # type: ignore[assignment]
    x0_low: Array = None  # type: ignore[assignment]
    x0_high: Array = None  # type: ignore[assignment]
    z0: Array = None  # type: ignore[assignment]
    box_low: Array = None  # type: ignore[assignment]
    box_high: Array = None  # type: ignore[assignment]
    z_bound: Array = None  # type: ignore[assignment]
    q_max: Array = None  # type: ignore[assignment]
    penalty: Array = None  # type: ignore[assignment]
    penalty_rate: Array = None  # type: ignore[assignment]


class PlantGymnaxEnv(environment.Environment):
    """The plant of eq. (1) as a gymnax environment (see the module notes).

    Parameters
    ----------
    plant : Plant
        The true plant (eq. (1)).
    cost : Cost
        Q(x), R of the reward (eq. (24)).
    observe : str or tuple of str
        Parts of the observation among ``"y"``, ``"x"``, ``"z"``, ``"t"``.
    substeps : int
        RK4 steps per control period.
    dtype : numpy dtype
        dtype of the observations (float32 default, or float64).
    **params
        The defaults of :meth:`make_params` (``dt``, ``u_max``, ``x0``, ...).
    """

    def __init__(
        self,
        plant: Plant,
        cost: Cost,
        observe: Any = "x",
        substeps: int = 4,
        dtype: Any = np.float32,
        **params: Any,
    ):
        super().__init__()
        self.plant = plant
        self.cost = cost
        self.parts = observe_parts(observe)
        self.observe = ",".join(self.parts)
        self.substeps = int(V.scalar("substeps", substeps, low=1, low_open=False, integer=True))
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise V.fail("dtype", dtype, "numpy.float32 or numpy.float64")
        self._params = self.make_params(**params)

    @classmethod
    def from_experiment(
        cls,
        exp: Experiment,
        *,
        observe: Any = "x",
        substeps: int = 4,
        dtype: Any = np.float32,
        **kw: Any,
    ) -> PlantGymnaxEnv:
        """The plant and cost of an experiment, with the defaults of the Gymnasium environment.

        ``kw``: ``dt``, ``x0``, ``z0``, ``x0_box``, ``u_max``, ``bound``, ``box``, ``z_bound``,
        ``max_steps``, ``termination_penalty``; the missing ones from the experiment
        (:func:`esorl._studies.env_defaults.env_defaults`, as ``PlantEnv.from_toml``).
        """
        kw = env_defaults(exp, kw)
        return cls(exp.plant, exp.controller.learner.cost, observe, substeps, dtype, **kw)

    def make_params(
        self,
        dt: float = 0.01,
        x0: Any = None,
        z0: Any = None,
        x0_box: Any = None,
        u_max: float = 100.0,
        bound: float = 1e3,
        max_steps: int = 2000,
        *,
        box: Any = None,
        z_bound: float | None = None,
        termination_penalty: float | str = "remaining",
    ) -> EnvParams:
        """The :class:`EnvParams` of these settings (names and defaults of ``PlantEnv``)."""
        n, p = self.plant.n, self.plant.p
        dt = V.positive("dt", dt)
        x0v = np.zeros(n) if x0 is None else V.vector("x0", x0, n)
        z0v = np.zeros(p) if z0 is None else V.vector("z0", z0, p)
        if x0_box is None:
            lo0, hi0 = x0v, x0v
        else:
            b0 = V.matrix("x0_box", x0_box, (n, 2))
            if not np.all(b0[:, 0] <= b0[:, 1]):
                raise V.fail("x0_box", x0_box, "rows [low, high] with low <= high")
            lo0, hi0 = b0[:, 0], b0[:, 1]
        u_max = V.positive("u_max", u_max)
        bound = V.positive("bound", bound)
        if box is None:
            bx = np.tile([-bound, bound], (n, 1)).astype(float)
        else:
            bx = V.matrix("box", box, (n, 2))
            if not np.all(bx[:, 0] < bx[:, 1]):
                raise V.fail("box", box, "rows [low, high] with low < high")
        zb = bound if z_bound is None else V.positive("z_bound", z_bound)
        steps = int(V.scalar("max_steps", max_steps, low=1, low_open=False, integer=True))
        q_max = max_state_cost(self.cost, bx)
        if isinstance(termination_penalty, str):
            if termination_penalty != "remaining":
                raise V.fail(
                    "termination_penalty", termination_penalty, "a number >= 0 or 'remaining'"
                )
            pen, rate = 0.0, dt * q_max
        else:
            pen = V.scalar("termination_penalty", termination_penalty, low=0.0, low_open=False)
            rate = 0.0
        f = jnp.asarray
        return EnvParams(
            max_steps_in_episode=steps, dt=f(dt), u_max=f(u_max), x0_low=f(lo0),
            x0_high=f(hi0), z0=f(z0v), box_low=f(bx[:, 0]), box_high=f(bx[:, 1]),
            z_bound=f(float(zb)), q_max=f(q_max), penalty=f(float(pen)), penalty_rate=f(rate),
        )  # fmt: skip

    @property
    def default_params(self) -> EnvParams:
        """The parameters given at construction (from the experiment with ``from_experiment``)."""
        return self._params

    # --- dynamics -----------------------------------------------------------------------------

    def _field(self, t: Array, s: tuple[Array, Array, Array], u: Array):
        x, z, _ = s
        dx, dz = self.plant.derivative(t, x, z, u)
        return dx, dz, self.cost.Q(x) + self.cost.R * u * u

    def advance(self, x: Array, z: Array, u: Array, t: Array, dt: Array):
        """The plant over [t, t + dt] with u held: ``(x, z, ∫ Q(x) + R u² dt)`` by RK4."""
        h = dt / self.substeps

        def axpy(a, s, k):
            return jax.tree_util.tree_map(lambda si, ki: si + a * ki, s, k)

        def body(i, c):
            s, tt = c
            k1 = self._field(tt, s, u)
            k2 = self._field(tt + h / 2, axpy(h / 2, s, k1), u)
            k3 = self._field(tt + h / 2, axpy(h / 2, s, k2), u)
            k4 = self._field(tt + h, axpy(h, s, k3), u)
            s = jax.tree_util.tree_map(
                lambda si, a, b, c_, d: si + h / 6 * (a + 2 * b + 2 * c_ + d), s, k1, k2, k3, k4
            )
            return s, tt + h

        s0 = (x, z, jnp.zeros((), dtype=x.dtype))
        (x1, z1, J), _ = jax.lax.fori_loop(0, self.substeps, body, (s0, t))
        return x1, z1, J

    # --- gymnax's interface -------------------------------------------------------------------

    def step_env(self, key: Array, state: EnvState, action: Any, params: EnvParams):
        """One control period (gymnax's transition; ``step`` adds the automatic reset)."""
        a = jnp.clip(jnp.reshape(jnp.asarray(action, dtype=state.x.dtype), (-1,))[0], -1.0, 1.0)
        u = params.u_max * a
        x1, z1, cost = self.advance(state.x, state.z, u, state.t, params.dt)
        finite = jnp.all(jnp.isfinite(x1)) & jnp.all(jnp.isfinite(z1)) & jnp.isfinite(cost)
        x1 = jnp.where(finite, x1, state.x)
        z1 = jnp.where(finite, z1, state.z)
        inside = jnp.all(x1 >= params.box_low) & jnp.all(x1 <= params.box_high)
        inside = inside & jnp.all(jnp.abs(z1) <= params.z_bound)
        terminated = jnp.logical_not(finite & inside)
        k = state.time + 1
        step_cost = jnp.where(finite, cost, params.dt * params.q_max)
        penalty = params.penalty + params.penalty_rate * (params.max_steps_in_episode - k)
        reward = -step_cost - jnp.where(terminated, penalty, 0.0)
        new = EnvState(time=k, x=x1, z=z1, t=state.t + params.dt)
        truncated = jnp.logical_and(k >= params.max_steps_in_episode, jnp.logical_not(terminated))
        done = jnp.logical_or(terminated, truncated)
        info = {"u": u, "terminated": terminated, "truncated": truncated,
                "discount": jnp.where(terminated, 0.0, 1.0)}  # fmt: skip
        obs = jax.lax.stop_gradient(self.get_obs(new, params))
        return obs, jax.lax.stop_gradient(new), reward, done, info

    def reset_env(self, key: Array, params: EnvParams):
        """x(0) uniform in the reset box (x(0) itself when fixed), z(0), t = 0."""
        x0 = jax.random.uniform(
            key, params.x0_low.shape, minval=params.x0_low, maxval=params.x0_high,
            dtype=params.x0_low.dtype,
        )  # fmt: skip
        state = EnvState(time=0, x=x0, z=params.z0, t=jnp.zeros((), dtype=x0.dtype))
        return self.get_obs(state, params), state

    def observation(self, x: Array, z: Array, t: Array, params: EnvParams) -> Array:
        """The observation of a plant state (the parts of ``observe``, clipped, cast)."""
        vals = []
        for part in self.parts:
            if part == "y":
                vals.append(jnp.reshape(x[0], (1,)))
            elif part == "x":
                vals.append(x)
            elif part == "z":
                vals.append(z)
            else:
                vals.append(jnp.reshape(t, (1,)))
        lo, hi = self._obs_bounds(params)
        return jnp.clip(jnp.concatenate(vals), lo, hi).astype(self.dtype)

    def get_obs(self, state: EnvState, params: EnvParams | None = None, key: Any = None) -> Array:
        """The observation of ``state`` (gymnax's ``get_obs``)."""
        return self.observation(state.x, state.z, state.t, params or self.default_params)

    def _obs_bounds(self, params: EnvParams) -> tuple[Array, Array]:
        lo: list[Array] = []
        hi: list[Array] = []
        p = self.plant.p
        for part in self.parts:
            if part == "y":
                lo.append(params.box_low[:1])
                hi.append(params.box_high[:1])
            elif part == "x":
                lo.append(params.box_low)
                hi.append(params.box_high)
            elif part == "z":
                lo.append(-params.z_bound * jnp.ones(p))
                hi.append(params.z_bound * jnp.ones(p))
            else:
                lo.append(jnp.zeros(1))
                hi.append(jnp.reshape(params.max_steps_in_episode * params.dt, (1,)))
        return jnp.concatenate(lo), jnp.concatenate(hi)

    def is_terminal(self, state: EnvState, params: EnvParams) -> Array:
        """Outside X, |z| > z_bound, or at the episode's end."""
        inside = jnp.all(state.x >= params.box_low) & jnp.all(state.x <= params.box_high)
        inside = inside & jnp.all(jnp.abs(state.z) <= params.z_bound)
        return jnp.logical_or(~inside, state.time >= params.max_steps_in_episode)

    @property
    def name(self) -> str:
        """gymnax's environment name."""
        return "esorl/Plant-gymnax"

    @property
    def num_actions(self) -> int:
        """One control input."""
        return 1

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        """a ∈ [-1, 1] (u = u_max a), of JAX's default float dtype (float64 in esorl: the RL
        library's exploration noise is drawn in it)."""
        return spaces.Box(-1.0, 1.0, (1,), dtype=jnp.result_type(float))

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        """The box of the observation's parts (X for y and x, ±z_bound, [0, T] for t)."""
        lo, hi = self._obs_bounds(params or self.default_params)
        return spaces.Box(lo, hi, (int(lo.shape[0]),), dtype=self.dtype)
