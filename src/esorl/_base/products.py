"""Small vector and matrix products, as multiply-and-sum or as XLA dots.

The closed loop's products are among 2-12 element vectors (φ_x, Γ, Θ, Q). On the CPU, XLA runs
every ``dot`` as its own kernel call, while a multiply-and-sum fuses with the element-wise
operations around it. For one trajectory the per-call overhead is most of the cost, so the
multiply-and-sum is faster (Example 1: one right-hand side 3.2 → 2.3 µs, a 20 s run best 21 →
17.5-19.8 ms). In a batch (``vmap`` over members) the products become matrix products, and there
the dot is faster (1000 members of Example 1 on 2 devices: 4.4 s with dots, 7.7 s with
multiply-and-sum). The form is chosen when the function is traced: multiply-and-sum by default,
dots inside :func:`as_dots`, which :func:`esorl.simulate_batch` traces its vector field with, and
which the data-grid terms use from a basis of 5 functions on (``_learning.GRID_DOTS_FROM_L``:
Example 2, l = 6, 126 → 45 ms per run). Same arithmetic either way, equal up to rounding.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import jax.numpy as jnp
from jax import Array

_DOTS: list[bool] = [False]


@contextmanager
def as_dots(on: bool = True) -> Iterator[None]:
    """Trace the products of the block as XLA dots (``on``) or as multiply-and-sum."""
    _DOTS.append(on)
    try:
        yield
    finally:
        _DOTS.pop()


def dots_now() -> bool:
    """Whether the products are being traced as dots."""
    return _DOTS[-1]


def dot(a: Array, b: Array) -> Array:
    """aᵀb of two vectors (the last axis)."""
    if _DOTS[-1]:
        return jnp.einsum("...i,...i->...", a, b)
    return jnp.sum(a * b, axis=-1)


def matvec(A: Array, x: Array) -> Array:
    """A x."""
    if _DOTS[-1]:
        return A @ x
    return jnp.sum(A * x, axis=-1)


def quad(x: Array, A: Array) -> Array:
    """xᵀ A x."""
    if _DOTS[-1]:
        return x @ A @ x
    return jnp.sum(x[..., :, None] * A * x[..., None, :], axis=(-2, -1))
