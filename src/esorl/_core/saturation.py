"""The smooth saturation s(ν) of Section III-A and the saturated outputs of eq. (28)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike


def s(nu: ArrayLike, eps: ArrayLike) -> Array:
    """The odd, C¹ saturation-like function s(ν) of Section III-A.

    For ν >= 0::

        s(ν) = ν                                   0 <= ν <= 1
             = ν + (ν - 1)/ε - (ν² - 1)/(2ε)        1 <= ν <= 1 + ε
             = 1 + ε/2                              ν > 1 + ε

    and s(-ν) = -s(ν). It is nondecreasing with 0 <= s'(ν) <= 1 and |s(ν) - sat(ν)| <= ε/2.

    Parameters
    ----------
    nu : array_like
        Argument ν (any shape).
    eps : array_like
        Width ε > 0 of the smooth transition (the paper uses the ESO's ε).
    """
    nu = jnp.asarray(nu)
    a = jnp.abs(nu)
    mid = a + (a - 1.0) / eps - (a * a - 1.0) / (2.0 * eps)
    out = jnp.where(a <= 1.0, a, jnp.where(a <= 1.0 + eps, mid, 1.0 + 0.5 * eps))
    return jnp.sign(nu) * out


def saturate(v: ArrayLike, bound: ArrayLike, eps: ArrayLike) -> Array:
    """Smoothly saturate ``v`` at ``bound``: ``M s(v/M)`` (eq. (28), Remark 1).

    Components whose bound is ``inf`` pass through unchanged.
    """
    v = jnp.asarray(v)
    bound = jnp.asarray(bound)
    finite = jnp.isfinite(bound)
    m = jnp.where(finite, bound, 1.0)
    return jnp.where(finite, m * s(v / m, eps), v)
