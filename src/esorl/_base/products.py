"""Small vector and matrix products, as multiply-and-sum or as XLA dots.

The closed loop's products are among 2-12 element vectors (φ_x, Γ, Θ, Q). On the CPU, XLA runs
every ``dot`` as its own kernel call, while a multiply-and-sum fuses with the element-wise
operations around it. For one trajectory the per-call overhead is most of the cost, so the
multiply-and-sum is faster (Example 1: one right-hand side 3.2 → 2.3 µs, a 20 s run best 21 →
17.5-19.8 ms). In a batch (``vmap`` over members) the products become matrix products, and there
the dot is faster (1000 members of Example 1 on 2 devices: 4.4 s with dots, 7.7 s with
multiply-and-sum). Same arithmetic either way, equal up to rounding.

The form is a static choice held by the modules that compute products, :class:`~esorl.Learner`
and :class:`~esorl.Cost`, in their ``products`` field: a :class:`Products` (:data:`SUMS` by
default, :data:`DOTS`). It has no array leaves, its ``dots`` flag is static (part of the tree's
structure: ``jax.jit`` and ``eqx.filter_jit`` trace each form once), and ``eqx.tree_at`` swaps
it. A vmapped solve (``esorl._loops.simulate.solve(..., batched=True)``) traces its loop with
:data:`DOTS` (:meth:`~esorl.Learner.with_dots`), and the data-grid terms use dots from a basis of
5 functions on (``esorl._core.learning.GRID_DOTS_FROM_L``: Example 2, l = 6, 126 → 45 ms per
run).

The quadratic form xᵀAx (ρ = 1 + γ μᵀΓμ of eq. (15)-(17) at every data point) is the one product
whose multiply-and-sum has an l×l intermediate per point: under ``vmap`` over N points, N×l×l.
XLA fuses it into the reduction up to l = 28, but at l = 36 (n = 8, quadratic basis) it writes
the N×l×l array out (N = 10⁴: 107 MB of temporaries, 71 ms per right-hand side at load 4). From
:data:`QUAD_DOT_FROM_L` functions on, :meth:`Products.quad` is computed as (xᵀA) x — one XLA dot
for xᵀA (under ``vmap`` a matrix product N×l · l×l) and a multiply-and-sum of length l — with
2 N l² flops and O(N l) memory (n = 8, N = 10⁴: 8.6 ms, 6 MB; ``benchmarks/bench_scaling.py
--quad``). Below it the multiply-and-sum is kept: every shipped example and zoo plant has l <= 10
and keeps its last bits.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jax import Array

#: From this vector length l on, :meth:`Products.quad` (multiply-and-sum form) is (xᵀA) x, one
#: dot and a sum of l products, instead of the sum of the l×l products x_i A_ij x_j. Chains, one
#: right-hand side of the paper's law, N = 1000, A/B in one process (load 4): l = 3, 6 equal
#: (0.96-1.24x), l = 10 1.9x faster, l = 15-28 1.7-3.5x, l = 36 6.3x (N = 10⁴: 8x, temporaries
#: 107 -> 6 MB; ``bench_scaling.py --quad`` reruns l = 36). 11 keeps the bits of every shipped
#: example (l <= 10).
QUAD_DOT_FROM_L = 11


class Products(eqx.Module):
    """The small products aᵀb, A x and xᵀAx as XLA dots (``dots``) or as multiply-and-sum."""

    dots: bool = eqx.field(static=True, default=False)

    def dot(self, a: Array, b: Array) -> Array:
        """aᵀb of two vectors (the last axis)."""
        if self.dots:
            return jnp.einsum("...i,...i->...", a, b)
        return jnp.sum(a * b, axis=-1)

    def matvec(self, A: Array, x: Array) -> Array:
        """A x."""
        if self.dots:
            return A @ x
        return jnp.sum(A * x, axis=-1)

    def quad(self, x: Array, A: Array) -> Array:
        """xᵀ A x (from :data:`QUAD_DOT_FROM_L` elements on, as (xᵀA) x: no l×l intermediate)."""
        if self.dots:
            return x @ A @ x
        if x.shape[-1] >= QUAD_DOT_FROM_L:
            return jnp.sum(jnp.einsum("...i,...ij->...j", x, A) * x, axis=-1)
        return jnp.sum(x[..., :, None] * A * x[..., None, :], axis=(-2, -1))


#: Multiply-and-sum: fastest for one trajectory (the default).
SUMS = Products(dots=False)
#: XLA dots: fastest under ``vmap``.
DOTS = Products(dots=True)


def is_products(node: object) -> bool:
    """``is_leaf`` for ``eqx.tree_at`` on a :class:`Products` (a node without leaves)."""
    return isinstance(node, Products)
