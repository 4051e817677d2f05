"""The defaults of esorl's RL environments, defined once (issue 14, items 3b and 5).

Both environments of an experiment's plant take their settings from here: the Gymnasium
:class:`esorl.gym.PlantEnv` (:mod:`esorl._adapters.gym`, ``PlantEnv.from_toml``) and the pure-JAX,
gymnax-style :class:`esorl._studies.gymnax_env.PlantGymnaxEnv` (``from_experiment``), so the two
agree on the control period, the initial state, the set X, the bound on z, u_max, the episode
length and the termination penalty.

* ``dt``: the experiment's ``[loop] sample_time``, else 10 ms;
* ``x0``, ``z0``: the experiment's initial plant state;
* ``box``: the set X (``[learning] grid.box``), ``z_bound`` its bound on z (when finite);
* ``u_max``: :func:`default_u_max`, twice the largest |u| over a grid of X of the control that
  cancels the nominal drift and applies the LQR of the linearised nominal model (eq. (2), (26));
* ``max_steps``: t_final / dt;
* the termination penalty ``"remaining"``: the cost of staying at the worst point of X for the
  rest of the episode, (max_steps - k) dt max_X Q (:func:`max_state_cost`).
"""

from __future__ import annotations

import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from esorl._base import validate as V
from esorl._config.experiment import Experiment
from esorl._core.plant import Cost, NominalModel
from esorl._core.reference import care

#: dt of an experiment without ``[loop] sample_time`` (s).
DEFAULT_DT = 0.01


def _grid(box: np.ndarray, points: int = 9) -> np.ndarray:
    axes = [np.linspace(lo, hi, points) for lo, hi in box]
    return np.array(list(itertools.product(*axes)), dtype=float)


def max_state_cost(cost: Cost, box: np.ndarray) -> float:
    """max Q(x) over a 9-point-per-axis grid of the box (its corners included)."""
    pts = jnp.asarray(_grid(box))
    return float(jnp.max(jax.vmap(cost.Q)(pts)))


def default_u_max(nominal: NominalModel, cost: Cost, box: np.ndarray) -> float:
    """2 max_X |(-f0(x) - K x)/g0(x)| over a grid of X (K: CARE of the linearised nominal model)."""
    _, K = care(nominal, cost)
    k = jnp.asarray(np.asarray(K).reshape(-1))
    pts = jnp.asarray(_grid(box))

    def u(x):
        return (-nominal.f0_raw(x) - k @ x) / nominal.g0_raw(x)

    return float(2.0 * jnp.max(jnp.abs(jax.vmap(u)(pts))))


def env_defaults(exp: Experiment, kw: dict[str, Any]) -> dict[str, Any]:
    """The keywords of an environment of ``exp``: ``kw`` with the experiment's defaults filled in.

    Sets ``dt``, ``x0``, ``z0``, ``box`` and ``z_bound`` (unless ``bound`` is given), ``u_max``
    and ``max_steps`` where ``kw`` lacks them (see the module notes); returns a new dict.
    """
    kw = dict(kw)
    h = exp.loop.sample_time
    kw.setdefault("dt", h if h is not None else DEFAULT_DT)
    kw.setdefault("x0", exp.x0)
    kw.setdefault("z0", exp.z0)
    cost = exp.controller.learner.cost
    if "bound" not in kw:
        kw.setdefault("box", exp.set_box)
        if np.isfinite(exp.z_bound):
            kw.setdefault("z_bound", float(exp.z_bound))
    if "u_max" not in kw:
        box = np.asarray(kw.get("box", exp.set_box), dtype=float)
        kw["u_max"] = default_u_max(exp.controller.nominal, cost, box)
    if "max_steps" not in kw:
        kw["max_steps"] = max(1, int(round(float(exp.t_final) / float(kw["dt"]))))
    return kw


#: What an environment can observe, in the order of its observation vector.
OBSERVE_PARTS = ("y", "x", "z", "t")


def observe_parts(observe: Any) -> tuple[str, ...]:
    """``observe`` of :class:`esorl.gym.PlantEnv` and :class:`esorl.gymnax.PlantGymnaxEnv`
    ("y", "x,z,t" or a list) as parts of :data:`OBSERVE_PARTS`, in that order."""
    raw = observe.split(",") if isinstance(observe, str) else list(observe)
    parts = tuple(str(p).strip() for p in raw)
    if not parts or any(p not in OBSERVE_PARTS for p in parts) or len(set(parts)) < len(parts):
        raise V.fail(
            "observe", observe, "parts of 'y', 'x', 'z', 't' (e.g. 'y', 'x', 'x,z,t'), no repeat"
        )
    return tuple(p for p in OBSERVE_PARTS if p in parts)
