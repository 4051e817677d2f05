"""Assumption A3 (eq. (29)): k_g = max |g(x, z, ω) - g0(x)| / min |g0(x̄)| over Ξ and X.

The plant's g may be written through the disturbance w or with an explicit t (``g(x, z, w, t)``).
Both are the same function of time once w = ω(t) is put in, so the maximum is taken over
(x, z, t) ∈ X × Z × [0, t_final] with w = ω(t): the pairs (ω(t), t) that occur. For a g without
an explicit t this is the maximum over W = ω([0, t_final]), the compact set of Section III-B; a g
with one is no longer evaluated at t = 0 only.
"""

from __future__ import annotations

import itertools
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base.export_cache import cached_closure, cached_jit, cached_json
from esorl._config.experiment import Experiment
from esorl._core.plant import NominalModel, Plant
from esorl._experiments.report import sample_box

#: Samples of X × Z × T in the first pass (the time axis gets what X × Z leaves, 16 to 256).
BUDGET = 1_000_000


def z_samples(p: int, c_z: float) -> np.ndarray:
    """Points of the ball Z = {‖z‖ <= c_z} (a grid of its box, kept inside the ball)."""
    if p == 0:
        return np.zeros((1, 0))
    a = 5 if p <= 3 else 3
    pts = np.array(list(itertools.product(*[np.linspace(-c_z, c_z, a)] * p)))
    return pts[np.linalg.norm(pts, axis=1) <= c_z * (1 + 1e-12)]


# The programs of the check: each one compiled program whose trace the export cache keeps, so
# that a fresh ``esorl check`` does not trace (eagerly, every operation on its own: seconds).


@cached_jit  # filter_jit, its trace kept by the export cache (esorl check in a fresh process)
def disturbance_at(plant: Plant, ts: Array) -> Array:
    """ω(t) at each of the times ``ts`` (one compiled program)."""
    return jax.vmap(plant.disturbance)(ts)


def _mismatch(plant: Plant, nom: NominalModel, x: Array, z: Array, t: Array) -> Array:
    return jnp.abs(plant.g(x, z, plant.disturbance(t), t) - nom.g0(x))


def _mismatch_batch(plant: Plant, nom: NominalModel, xs: Array, zs: Array, ts: Array) -> Array:
    return jax.vmap(_mismatch, in_axes=(None, None, 0, 0, 0))(plant, nom, xs, zs, ts)


def _abs_g0(nom: NominalModel, x: Array) -> Array:
    return jnp.abs(nom.g0(x))


def _abs_g0_batch(nom: NominalModel, xs: Array) -> Array:
    return jax.vmap(_abs_g0, in_axes=(None, 0))(nom, xs)


def disturbance_range(exp: Experiment, samples: int = 4001) -> tuple[float, float]:
    """[min, max] of ω(t) over t in [0, t_final] (the compact set W of Section III-B), sampled."""
    t = jnp.linspace(0.0, exp.t_final, samples)
    w = np.asarray(disturbance_at(exp.plant, t))
    return float(w.min()), float(w.max())


def _times(exp: Experiment, count: int) -> np.ndarray:
    """``count`` uniform times of [0, t_final] and the times where ω is largest and smallest."""
    dense = np.linspace(0.0, exp.t_final, 4001)
    w = np.asarray(disturbance_at(exp.plant, dense))
    extra = dense[[int(np.argmin(w)), int(np.argmax(w))]]
    return np.unique(np.concatenate([np.linspace(0.0, exp.t_final, count), extra]))


def control_gain_ratio(exp: Experiment) -> tuple[float, dict[str, Any]]:
    """k_g of eq. (29), the numerator over (x, z, t) with w = ω(t) (see the module docstring).

    Both extrema are found by dense sampling followed by a bounded local optimisation (SciPy
    L-BFGS-B) from the best samples, after a scan of 4001 times at each; Z is the box of
    half-width ``z_bound`` intersected with the ball (the optimiser works on the box, a slight
    over-estimate of the ball's maximum).

    The result is kept in the export cache where it is on
    (:func:`esorl._base.export_cache.cached_json`): it depends only on the plant, the nominal
    model, X, ``z_bound`` and ``t_final`` (the computation sees nothing else of ``exp``), the
    library versions of every key (SciPy's included) and what the compiled programs depend on,
    so that a warm ``esorl check`` does not import ``scipy.optimize`` (0.4-0.7 s) nor redo the
    optimisations.

    Returns
    -------
    (float, dict)
        k_g and ``max_mismatch``, ``min_abs_g0``, ``W`` (the range of ω), ``t_range``,
        ``at`` (x, z, t, w of the largest mismatch), ``z_bound``, ``samples``.
    """
    nom = exp.controller.nominal
    box, z_bound, t_final = np.asarray(exp.set_box), exp.z_bound, exp.t_final
    inputs = SimpleNamespace(
        plant=exp.plant, controller=SimpleNamespace(nominal=nom), set_box=box, z_bound=z_bound,
        t_final=t_final,
    )  # fmt: skip
    kg, info = cached_json(
        "control_gain_ratio",
        (exp.plant, nom, box, z_bound, t_final),
        "",
        lambda: list(_gain_ratio(inputs)),
    )
    return kg, info


def _gain_ratio(exp: Any) -> tuple[float, dict[str, Any]]:
    """:func:`control_gain_ratio` computed; ``exp`` holds only the inputs it is keyed by."""
    from scipy.optimize import minimize

    plant = exp.plant
    nom = exp.controller.nominal
    n, p = plant.n, plant.p
    X = sample_box(exp.set_box, max_points=4000)
    Z = z_samples(p, exp.z_bound)
    T = _times(exp, int(np.clip(BUDGET // (X.shape[0] * Z.shape[0]), 16, 256)))
    nx, nz, nt = X.shape[0], Z.shape[0], T.size  # every (x, z, t), t fastest
    xs = np.repeat(X, nz * nt, axis=0)
    zs = np.tile(np.repeat(Z, nt, axis=0), (nx, 1))
    ts = np.tile(T, nx * nz)

    # the models are constants of these programs (as in a jit of a closure over them)
    batched = cached_closure(_mismatch_batch, plant, nom)
    single = cached_closure(_mismatch, plant, nom)
    abs_g0 = cached_closure(_abs_g0, nom)
    num = np.asarray(batched(xs, zs, ts))
    dense = np.linspace(0.0, exp.t_final, 4001)

    def neg_mismatch(v):
        return -float(single(np.asarray(v[:n]), np.asarray(v[n : n + p]), np.asarray(v[-1])))

    bounds = [tuple(b) for b in exp.set_box] + [(-exp.z_bound, exp.z_bound)] * p
    bounds += [(0.0, exp.t_final)]
    best = (float(num.max()), int(np.argmax(num)))
    at = np.concatenate([xs[best[1]], zs[best[1]], [ts[best[1]]]])
    for i in np.argsort(num)[-3:]:
        scan = np.asarray(
            batched(np.tile(xs[i], (dense.size, 1)), np.tile(zs[i], (dense.size, 1)), dense)
        )
        v0 = np.concatenate([xs[i], zs[i], [dense[int(np.argmax(scan))]]])
        res = minimize(neg_mismatch, v0, method="L-BFGS-B", bounds=bounds)
        for val, v in ((float(scan.max()), v0), (-float(res.fun), res.x)):
            if val > best[0]:
                best, at = (val, i), np.asarray(v)
    Xg = sample_box(exp.set_box)
    g0 = np.asarray(cached_closure(_abs_g0_batch, nom)(Xg))
    best_g0 = float(g0.min())
    for i in np.argsort(g0)[:3]:
        res = minimize(
            lambda v: float(abs_g0(np.asarray(v))),
            Xg[i],
            method="L-BFGS-B",
            bounds=[tuple(b) for b in exp.set_box],
        )
        best_g0 = min(best_g0, float(res.fun))
    t_at = float(at[-1])
    return best[0] / best_g0, {
        "max_mismatch": best[0],
        "min_abs_g0": best_g0,
        "W": list(disturbance_range(exp)),
        "t_range": [0.0, float(exp.t_final)],
        "at": {
            "x": at[:n].tolist(),
            "z": at[n : n + p].tolist(),
            "t": t_at,
            "w": float(disturbance_at(plant, np.asarray([t_at]))[0]),
        },
        "z_bound": exp.z_bound,
        "samples": int(num.size),
    }
