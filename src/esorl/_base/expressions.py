"""Safe parsing of plant, nominal-model, cost and basis expressions.

An expression string is parsed with Python's :mod:`ast` (never evaluated), every node is checked
against a whitelist (numbers, the allowed symbols, + - * / **, and the functions in
:data:`FUNCTIONS`), and the tree is rebuilt as a :mod:`sympy` expression. The sympy expression is
then turned into a JAX function with :func:`sympy.lambdify`.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import jax.numpy as jnp
import sympy as sp

from esorl._base.errors import ExpressionError

#: Functions an expression may call, with their sympy counterparts.
FUNCTIONS: dict[str, Callable[..., sp.Expr]] = {
    "sin": sp.sin,
    "cos": sp.cos,
    "tan": sp.tan,
    "asin": sp.asin,
    "acos": sp.acos,
    "atan": sp.atan,
    "atan2": sp.atan2,
    "sinh": sp.sinh,
    "cosh": sp.cosh,
    "tanh": sp.tanh,
    "exp": sp.exp,
    "log": sp.log,
    "sqrt": sp.sqrt,
    "abs": sp.Abs,
    "sign": sp.sign,
    "min": sp.Min,
    "max": sp.Max,
}

#: Named constants an expression may use.
CONSTANTS: dict[str, sp.Expr] = {"pi": sp.pi, "e": sp.E}

_BINOPS: dict[type, Callable[[sp.Expr, sp.Expr], sp.Expr]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


def parse(
    text: str, symbols: Sequence[str], *, name: str, names: Mapping[str, sp.Expr] | None = None
) -> sp.Expr:
    """Parse ``text`` into a sympy expression over ``symbols``.

    Parameters
    ----------
    text : str
        The expression, in Python syntax restricted to arithmetic and :data:`FUNCTIONS`.
    symbols : sequence of str
        Symbol names the expression may use (for example ``x1, x2, z1, w, t``).
    name : str
        Parameter name used in error messages (for example ``"[plant] f"``).
    names : mapping, optional
        Further names the expression may use, each standing for an expression: the experiment's
        ``[constants]``, and ``f0``, ``g0`` in the plant's f and g.

    Raises
    ------
    ExpressionError
        For a syntax error, an unknown symbol or function, or any non-arithmetic construct.
    """
    if isinstance(text, int | float) and not isinstance(text, bool):
        return sp.Float(text) if isinstance(text, float) else sp.Integer(text)
    if not isinstance(text, str):
        raise ExpressionError(f"{name}: got {text!r}; expected an expression string")
    allowed = {s: sp.Symbol(s, real=True) for s in symbols}
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as err:
        raise ExpressionError(
            f"{name}: got {text!r}; expected a valid expression ({err.msg})"
        ) from None

    def bad(node: ast.AST, what: str) -> ExpressionError:
        seg = ast.get_source_segment(text.strip(), node) or type(node).__name__
        return ExpressionError(
            f"{name}: got {text!r}; {what} '{seg}' is not allowed; {_help(symbols)}"
        )

    def build(node: ast.AST) -> sp.Expr:
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise bad(node, "the constant")
            return sp.Integer(node.value) if isinstance(node.value, int) else sp.Float(node.value)
        if isinstance(node, ast.Name):
            if node.id in allowed:
                return allowed[node.id]
            if names is not None and node.id in names:
                return names[node.id]
            if node.id in CONSTANTS:
                return CONSTANTS[node.id]
            raise bad(node, "the symbol")
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            return _BINOPS[type(node.op)](build(node.left), build(node.right))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            arg = build(node.operand)
            return -arg if isinstance(node.op, ast.USub) else arg
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise bad(node.func, "the construct")
            if node.func.id not in FUNCTIONS:
                raise bad(node.func, "the function")
            if node.keywords:
                raise bad(node, "the keyword argument in")
            return FUNCTIONS[node.func.id](*[build(a) for a in node.args])
        raise bad(node, "the construct")

    try:
        return build(tree)
    except ExpressionError:
        raise
    except (TypeError, ValueError) as err:
        raise ExpressionError(f"{name}: got {text!r}; expected a valid expression ({err})") from err


def _help(symbols: Sequence[str]) -> str:
    syms = ", ".join(symbols) if symbols else "(none)"
    return (
        f"expected arithmetic (+ - * / **) on numbers, the symbols {syms}, the constants pi, e, "
        f"and the functions {', '.join(FUNCTIONS)}"
    )


def to_jax(exprs: Sequence[sp.Expr], symbols: Sequence[str]) -> Callable[..., jnp.ndarray]:
    """Compile sympy expressions over ``symbols`` into one JAX function returning a vector.

    The returned function takes one scalar per symbol (in order) and returns an array of shape
    ``(len(exprs),)`` in float64. Identical expressions give the identical function object, so
    JAX's compilation cache is shared between experiments that differ only in numbers.
    """
    return _to_jax(tuple(exprs), tuple(symbols))


@functools.lru_cache(maxsize=512)
def _to_jax(exprs: tuple[sp.Expr, ...], symbols: tuple[str, ...]) -> Callable[..., jnp.ndarray]:
    syms = [sp.Symbol(s, real=True) for s in symbols]
    fns = [sp.lambdify(syms, e, modules="jax") for e in exprs]

    def fn(*args: jnp.ndarray) -> jnp.ndarray:
        ref = jnp.asarray(args[0]) if args else jnp.asarray(0.0)
        vals = [jnp.asarray(f(*args), dtype=jnp.float64) for f in fns]
        return jnp.stack([jnp.broadcast_to(v, ref.shape) for v in vals])

    return fn


def symbol_names(prefix: str, count: int) -> list[str]:
    """``["x1", "x2", ...]`` for ``prefix="x"``."""
    return [f"{prefix}{i + 1}" for i in range(count)]


@dataclass(frozen=True)
class StateFn:
    """``x -> fn(*x)[index]`` (or the whole vector when ``index`` is None); compares by value."""

    fn: Callable[..., jnp.ndarray]
    index: int | None = None

    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        out = self.fn(*x)
        return out if self.index is None else out[self.index]


@dataclass(frozen=True)
class PlantFn:
    """``(x, z, w, t) -> fn(*x, *z, w, t)[index]`` (whole vector when ``index`` is None)."""

    fn: Callable[..., jnp.ndarray]
    index: int | None = None

    def __call__(
        self, x: jnp.ndarray, z: jnp.ndarray, w: jnp.ndarray, t: jnp.ndarray
    ) -> jnp.ndarray:
        out = self.fn(*x, *z, w, t)
        return out if self.index is None else out[self.index]


@dataclass(frozen=True)
class TimeFn:
    """``t -> fn(t)[0]``."""

    fn: Callable[..., jnp.ndarray]

    def __call__(self, t: jnp.ndarray) -> jnp.ndarray:
        return self.fn(t)[0]
