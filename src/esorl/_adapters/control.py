"""python-control adapter: the plant and the controller as ``control.nlsys`` systems.

>>> import control as ct
>>> from esorl.control_adapter import closed_loop, controller_system, initial_state, plant_system
>>> P = plant_system(exp.plant)                           # input 'u', output 'y'
>>> C = controller_system(exp.controller)                 # input 'y', output 'u'
>>> loop = closed_loop(P, C)                              # ct.interconnect of the two
>>> X0 = initial_state(exp.x0, exp.z0, exp.state0)        # plant states, then the controller's
>>> resp = ct.input_output_response(loop, T, 0, X0=X0)

The plant's states are ``x1..xn, z1..zp``; the controller's are x̂ (n+1), Θv (l), Θc (l) and Γ
(l², row-major). The controller has no direct feedthrough: u = eq. (27) of its state. The eq. (16)
indicator is evaluated literally at each call (as :func:`esorl.simulate` does with
``gamma_switch="indicator"``). The right-hand sides are JAX functions compiled once, called with
NumPy arrays by SciPy's integrator.
"""

from __future__ import annotations

from typing import Any

import control as ct
import jax
import jax.numpy as jnp
import numpy as np

from esorl._core.controller import ControlLaw, ControllerState
from esorl._core.plant import Plant


def plant_system(plant: Plant, name: str = "plant") -> ct.NonlinearIOSystem:
    """The plant (eq. (1)) as ``control.nlsys``: states x, z; input ``u``; output ``y = x_1``."""
    n, p = plant.n, plant.p

    @jax.jit
    def f(t, s, u):
        dx, dz = plant.derivative(t, s[:n], s[n:], u[0])
        return jnp.concatenate([dx, dz])

    def upd(t, s, u, params):
        return np.asarray(f(float(t), jnp.asarray(s, float), jnp.atleast_1d(jnp.asarray(u, float))))

    def out(t, s, u, params):
        return np.asarray([s[0]])

    states = [f"x{i + 1}" for i in range(n)] + [f"z{i + 1}" for i in range(p)]
    return ct.nlsys(upd, out, inputs=["u"], outputs=["y"], states=states, name=name)


def _pack(c: ControllerState) -> jnp.ndarray:
    alpha = jnp.asarray(c.alpha, dtype=float).reshape(-1)  # law "pi" only (else zero-size)
    return jnp.concatenate([c.xhat, c.theta_v, c.theta_c, c.Gamma.reshape(-1), alpha])


def _unpack(v: jnp.ndarray, m: int, l: int) -> ControllerState:
    k = m + 2 * l + l * l
    G = v[m + 2 * l : k].reshape(l, l)
    return ControllerState(v[:m], v[m : m + l], v[m + l : m + 2 * l], G, v[k:])


def controller_system(law: ControlLaw, *, name: str = "controller") -> ct.NonlinearIOSystem:
    """The controller (ESO + learning laws + eq. (27)) as ``control.nlsys``: input y, output u.

    A ``control.nlsys`` holds no initial state: give the controller's with the closed loop's
    (:func:`initial_state`, or :func:`controller_state_vector` of a
    :class:`~esorl.ControllerState`).
    """
    m, l = law.n + 1, law.learner.size

    @jax.jit
    def f(s, y):
        c = _unpack(s, m, l)
        return _pack(law.derivative(c, y, law.control(c), None))

    @jax.jit
    def g(s):
        return law.control(_unpack(s, m, l))

    def upd(t, s, y, params):
        return np.asarray(f(jnp.asarray(s, float), jnp.asarray(np.reshape(y, -1)[0], float)))

    def out(t, s, y, params):
        return np.asarray([g(jnp.asarray(s, float))])

    states = (
        [f"xhat{i + 1}" for i in range(m)]
        + [f"theta_v{i}" for i in range(l)]
        + [f"theta_c{i}" for i in range(l)]
        + [f"Gamma{i}_{j}" for i in range(l) for j in range(l)]
        + ["alpha"] * law.learner.law.extra_size
    )
    return ct.nlsys(upd, out, inputs=["y"], outputs=["u"], states=states, name=name)


def controller_state_vector(state: ControllerState) -> np.ndarray:
    """The controller state as the flat vector of :func:`controller_system`."""
    return np.asarray(_pack(ControllerState(*(jnp.asarray(a, float) for a in state))))


def closed_loop(plant_sys: Any, ctrl_sys: Any, name: str = "esorl_loop") -> Any:
    """``control.interconnect`` of the plant and the controller (u and y connected by name)."""
    return ct.interconnect([plant_sys, ctrl_sys], inputs=[], outputs=["y", "u"], name=name)


def initial_state(x0: Any, z0: Any, state0: ControllerState) -> np.ndarray:
    """Initial state vector of :func:`closed_loop` (plant states first, then the controller's)."""
    x = np.atleast_1d(np.asarray(x0, float))
    z = np.atleast_1d(np.asarray([] if z0 is None else z0, float))
    return np.concatenate([x, z, controller_state_vector(state0)])
