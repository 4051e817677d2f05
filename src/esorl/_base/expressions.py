"""Safe parsing of plant, nominal-model, cost and basis expressions.

An expression string is parsed with Python's :mod:`ast` (never evaluated), every node is checked
against a whitelist (numbers, the allowed symbols, + - * / **, and the functions in
:data:`FUNCTIONS`), and the tree is rebuilt as a :mod:`sympy` expression. The sympy expression is
then turned into a JAX function with :func:`sympy.lambdify`, its ``sin``, ``cos`` and ``tan``
those of :mod:`esorl._base.once` (the same values, computed once per value by XLA's CPU fusion).

sympy is imported when an expression is first parsed, not with this module: a warm ``esorl run``
takes its functions from the expression cache (:func:`portable`, :func:`rebuild`,
:func:`cache_key`; :mod:`esorl._config.experiment` keeps the entries next to the export cache) and
never loads sympy (0.4 s of imports, 0.2 s of parsing).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib
import importlib.metadata
import itertools
import json
import linecache
import math
import sys
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from esorl._base import once
from esorl._base.errors import ExpressionError

if TYPE_CHECKING:
    import sympy as sp

#: At most this many characters in one expression.
MAX_LENGTH = 10_000
#: At most this many syntax nodes (numbers, symbols, operations, calls) in one expression.
MAX_NODES = 2_000
#: At most this nesting depth (a chain of ``+ -``, or of ``* /``, counts as one level).
MAX_DEPTH = 100
#: Every constant (literal or constant subexpression) is finite and at most this in magnitude.
MAX_CONSTANT = 1e300
#: A constant exponent of a non-constant base is at most this in magnitude (``x1**100``).
MAX_EXPONENT = 100

#: The functions an expression may call (:data:`FUNCTIONS` maps them to sympy's).
FUNCTION_NAMES = (
    "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "exp", "log",
    "sqrt", "abs", "sign", "min", "max",
)  # fmt: skip
#: The named constants an expression may use (:data:`CONSTANTS` maps them to sympy's).
CONSTANT_NAMES = ("pi", "e")


@functools.lru_cache(maxsize=1)
def _sympy_tables() -> tuple[dict[str, Callable[..., sp.Expr]], dict[str, sp.Expr]]:
    """``FUNCTIONS`` and ``CONSTANTS``: each name with its sympy counterpart (imports sympy)."""
    import sympy as sp

    functions: dict[str, Callable[..., sp.Expr]] = {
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
    assert tuple(functions) == FUNCTION_NAMES
    constants: dict[str, sp.Expr] = {"pi": sp.pi, "e": sp.E}
    assert tuple(constants) == CONSTANT_NAMES
    return functions, constants


def __getattr__(name: str) -> Any:
    """``FUNCTIONS`` (name -> sympy function) and ``CONSTANTS`` (name -> sympy constant), built
    when first used (they import sympy)."""
    if name == "FUNCTIONS":
        return _sympy_tables()[0]
    if name == "CONSTANTS":
        return _sympy_tables()[1]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: The float counterparts of :data:`FUNCTIONS`, used to fold constant subexpressions safely.
_FLOAT_FUNCTIONS: dict[str, Callable[..., float]] = {
    "sin": math.sin,
    "cos": math.cos,
    "tan": math.tan,
    "asin": math.asin,
    "acos": math.acos,
    "atan": math.atan,
    "atan2": math.atan2,
    "sinh": math.sinh,
    "cosh": math.cosh,
    "tanh": math.tanh,
    "exp": math.exp,
    "log": math.log,
    "sqrt": math.sqrt,
    "abs": abs,
    "sign": lambda v: float((v > 0) - (v < 0)),
    "min": min,
    "max": max,
}
_FLOAT_CONSTANTS = {"pi": math.pi, "e": math.e}
_FLOAT_BINOPS: dict[type, Callable[[float, float], float | complex]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}
#: Operators that chain without adding depth: ``+ -`` (1) and ``* /`` (2).
_CHAIN = {ast.Add: 1, ast.Sub: 1, ast.Mult: 2, ast.Div: 2}

_BINOPS: dict[type, Callable[[Any, Any], Any]] = {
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

    The text is bounded before anything is built (at most :data:`MAX_LENGTH` characters,
    :data:`MAX_NODES` syntax nodes, nesting depth :data:`MAX_DEPTH`, a chain of ``+ -`` or of
    ``* /`` counting as one level), and every constant subexpression is first evaluated in floats:
    a division by zero, a value outside a function's domain (``log(0)``, ``sqrt(-1)``), a
    non-finite constant or one larger than :data:`MAX_CONSTANT` in magnitude (``9**9**9``,
    ``exp(1000)``) is rejected before sympy evaluates anything exactly. A constant exponent of a
    non-constant base is bounded by :data:`MAX_EXPONENT`.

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
        For a syntax error, an unknown symbol or function, any non-arithmetic construct, an
        expression over the bounds, or a constant that is not a finite real number.
    """
    import sympy as sp

    FUNCTIONS, CONSTANTS = _sympy_tables()
    if isinstance(text, int | float) and not isinstance(text, bool):
        if abs(text) > MAX_CONSTANT or not math.isfinite(text):  # no float() of a huge int
            raise ExpressionError(
                f"{name}: got {_shown(text)}; expected a finite number of magnitude <= "
                f"{MAX_CONSTANT:g}"
            )
        return sp.Float(text) if isinstance(text, float) else sp.Integer(text)
    if not isinstance(text, str):
        raise ExpressionError(f"{name}: got {_shown(text)}; expected an expression string")
    src = text.strip()
    if len(src) > MAX_LENGTH:
        raise ExpressionError(
            f"{name}: got {_shown(text)} ({len(src)} characters); expected an expression of at "
            f"most {MAX_LENGTH} characters"
        )
    allowed = {s: sp.Symbol(s, real=True) for s in symbols}
    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError as err:
        raise ExpressionError(
            f"{name}: got {_shown(text)}; expected a valid expression ({err.msg})"
        ) from None
    except (RecursionError, MemoryError):
        raise ExpressionError(
            f"{name}: got {_shown(text)}; expected an expression nested at most {MAX_DEPTH} deep "
            "(Python's parser ran out of depth)"
        ) from None
    except ValueError as err:  # an integer literal of more than 4300 digits
        raise ExpressionError(
            f"{name}: got {_shown(text)}; expected constants of magnitude <= {MAX_CONSTANT:g} "
            f"({err})"
        ) from None
    _check_size(tree, name, text)

    def seg_of(node: ast.AST) -> str:
        return ast.get_source_segment(src, node) or type(node).__name__

    def bad(node: ast.AST, what: str) -> ExpressionError:
        return ExpressionError(
            f"{name}: got {_shown(text)}; {what} '{seg_of(node)}' is not allowed; {_help(symbols)}"
        )

    def bad_value(node: ast.AST, problem: str) -> ExpressionError:
        return ExpressionError(
            f"{name}: got {_shown(text)}; '{seg_of(node)}' {problem}; expected constants that "
            f"are finite real numbers of magnitude <= {MAX_CONSTANT:g}"
        )

    def folded(node: ast.AST, compute: Callable[[], float | complex]) -> float:
        """A constant subexpression evaluated in floats, or the reason it is rejected."""
        try:
            v = compute()
        except ZeroDivisionError:
            raise bad_value(node, "divides by zero") from None
        except OverflowError:
            raise bad_value(node, "is too large") from None
        except ValueError:
            raise bad_value(node, "is undefined (outside the function's domain)") from None
        if isinstance(v, complex):
            raise bad_value(node, "is not a real number")
        if math.isnan(v):
            raise bad_value(node, "is undefined")
        if not math.isfinite(v) or abs(v) > MAX_CONSTANT:
            raise bad_value(node, "is too large" if math.isfinite(v) else "is not finite")
        return v

    # build returns the sympy expression and, for a constant subexpression, its float value
    Built = tuple[sp.Expr, float | None]

    def constant(node: ast.Constant) -> Built:
        v = node.value
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise bad(node, "the constant")
        if isinstance(v, int):
            if abs(v) > MAX_CONSTANT:
                raise bad_value(node, "is too large")
            return sp.Integer(v), float(v)
        if not math.isfinite(v):
            raise bad_value(node, "is not finite")
        if abs(v) > MAX_CONSTANT:
            raise bad_value(node, "is too large")
        return sp.Float(v), v

    def binop(node: ast.BinOp, left: Built, right: Built) -> Built:
        (a, av), (b, bv) = left, right
        op = type(node.op)
        if op is ast.Div and bv == 0.0:
            raise bad_value(node, "divides by zero")
        if op is ast.Pow:
            if av == 0.0 and bv is not None and bv < 0:
                raise bad_value(node, "divides by zero")
            if av is None and bv is not None and abs(bv) > MAX_EXPONENT:
                raise bad_value(node, f"has an exponent larger than {MAX_EXPONENT} in magnitude")
        v = None
        if av is not None and bv is not None:
            x, y = av, bv
            v = folded(node, lambda: _FLOAT_BINOPS[op](x, y))
        return _BINOPS[op](a, b), v

    def build(node: ast.AST) -> Built:
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant):
            return constant(node)
        if isinstance(node, ast.Name):
            if node.id in allowed:
                return allowed[node.id], None
            if names is not None and node.id in names:
                e = names[node.id]
                return e, (float(e) if isinstance(e, sp.Number) else None)
            if node.id in CONSTANTS:
                return CONSTANTS[node.id], _FLOAT_CONSTANTS[node.id]
            raise bad(node, "the symbol")
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            # a left-nested chain (a + b - c + ..., a * b / c ...) is folded in a loop, in the
            # order Python would, so a long sum does not recurse
            chain: list[ast.BinOp] = []
            head: ast.AST = node
            while isinstance(head, ast.BinOp) and type(head.op) in _BINOPS:
                chain.append(head)
                if type(head.op) is ast.Pow:
                    break
                head = head.left
            if type(chain[-1].op) is ast.Pow:
                last = chain.pop()
                acc = binop(last, build(last.left), build(last.right))
            else:
                acc = build(head)
            for link in reversed(chain):
                acc = binop(link, acc, build(link.right))
            return acc
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            arg, v = build(node.operand)
            if isinstance(node.op, ast.UAdd):
                return arg, v
            return -arg, (None if v is None else -v)
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise bad(node.func, "the construct")
            fname = node.func.id
            if fname not in FUNCTIONS:
                raise bad(node.func, "the function")
            if node.keywords:
                raise bad(node, "the keyword argument in")
            args = [build(a) for a in node.args]
            v = None
            if args and all(av is not None for _, av in args):
                vals = [float(av) for _, av in args if av is not None]
                if fname == "log" and len(vals) == 1 and vals[0] == 0.0:
                    raise bad_value(node, "is infinite (log(0))")
                try:
                    v = folded(node, lambda: _FLOAT_FUNCTIONS[fname](*vals))
                except TypeError as err:
                    raise ExpressionError(
                        f"{name}: got {_shown(text)}; expected a valid expression ({err})"
                    ) from None
            return FUNCTIONS[fname](*[e for e, _ in args]), v
        raise bad(node, "the construct")

    try:
        expr, _ = build(tree)
    except ExpressionError:
        raise
    except (TypeError, ValueError) as err:
        raise ExpressionError(
            f"{name}: got {_shown(text)}; expected a valid expression ({err})"
        ) from err
    except RecursionError:
        raise ExpressionError(
            f"{name}: got {_shown(text)}; expected an expression nested at most {MAX_DEPTH} deep"
        ) from None
    _check_values(expr, name, text)
    return expr


def _shown(text: object) -> str:
    """``repr`` of a received value, cut to 120 characters."""
    try:
        r = repr(text)
    except ValueError:  # an int of more than 4300 digits
        r = f"an integer of {text.bit_length() if isinstance(text, int) else '?'} bits"
    return r if len(r) <= 120 else r[:117] + "..."


def _check_size(tree: ast.AST, name: str, text: str) -> None:
    """At most :data:`MAX_NODES` nodes and nesting depth :data:`MAX_DEPTH` (iteratively)."""
    count = 0
    stack: list[tuple[ast.AST, int]] = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        count += isinstance(node, ast.expr)  # numbers, names, operations, calls (not op tokens)
        if count > MAX_NODES:
            raise ExpressionError(
                f"{name}: got {_shown(text)}; expected an expression of at most {MAX_NODES} "
                "terms and operations"
            )
        if depth > MAX_DEPTH:
            raise ExpressionError(
                f"{name}: got {_shown(text)}; expected an expression nested at most {MAX_DEPTH} "
                "deep"
            )
        for child in ast.iter_child_nodes(node):
            same = (
                isinstance(node, ast.BinOp)
                and isinstance(child, ast.BinOp)
                and child is node.left
                and _CHAIN.get(type(child.op), 0) == _CHAIN.get(type(node.op), -1)
            )
            stack.append((child, depth if same else depth + 1))


def _check_values(expr: sp.Expr, name: str, text: str) -> None:
    """What sympy made of the expression: no ∞, no undefined or complex value, no huge number."""
    import sympy as sp

    problem = None
    if expr.has(sp.zoo, sp.oo, -sp.oo):
        problem = "is infinite (a division by zero)"
    elif expr.has(sp.nan):
        problem = "is undefined"
    elif expr.has(sp.I):
        problem = "is not a real number"
    else:
        for a in expr.atoms(sp.Number):
            try:
                big = not math.isfinite(float(a)) or abs(float(a)) > MAX_CONSTANT
            except (OverflowError, TypeError, ValueError):
                big = True
            if big:
                problem = "has a constant too large"
                break
    if problem is not None:
        raise ExpressionError(
            f"{name}: got {_shown(text)}; the expression {problem}; expected constants that are "
            f"finite real numbers of magnitude <= {MAX_CONSTANT:g}"
        )


def _help(symbols: Sequence[str]) -> str:
    syms = ", ".join(symbols) if symbols else "(none)"
    return (
        f"expected arithmetic (+ - * / **) on numbers, the symbols {syms}, the constants pi, e, "
        f"and the functions {', '.join(FUNCTION_NAMES)}"
    )


def to_jax(
    exprs: Sequence[sp.Expr], symbols: Sequence[str], names: Sequence[str] | None = None
) -> Callable[..., jnp.ndarray]:
    """Compile sympy expressions over ``symbols`` into one JAX function returning a vector.

    The returned function takes one scalar per symbol (in order) and returns an array of shape
    ``(len(exprs),)`` in float64. Identical expressions give the identical function object, so
    JAX's compilation cache is shared between experiments that differ only in numbers.

    Each expression is printed and traced once (abstractly, :func:`jax.eval_shape`) here: any
    failure of the sympy -> JAX step, or a result that is not one real number, raises an
    :class:`~esorl.ExpressionError` naming ``names[i]`` (the TOML key), not a traceback later.
    """
    try:
        return _to_jax(tuple(exprs), tuple(symbols))
    except _CompileError as err:
        i, cause = err.args
        key = names[i] if names is not None and i < len(names) else f"expression {i}"
        raise ExpressionError(
            f"{key}: got {_shown(str(exprs[i]))}; expected an expression that compiles to a real "
            f"JAX function ({cause})"
        ) from None


class _CompileError(Exception):
    """The index of the expression that failed to compile, and why."""


@functools.lru_cache(maxsize=512)
def _to_jax(exprs: tuple[sp.Expr, ...], symbols: tuple[str, ...]) -> Callable[..., jnp.ndarray]:
    import sympy as sp

    syms = [sp.Symbol(s, real=True) for s in symbols]
    fns = []
    spec = jax.ShapeDtypeStruct((), jnp.float64)
    for i, e in enumerate(exprs):
        try:
            f = sp.lambdify(syms, e, modules=[once.NAMESPACE, "jax"])  # sin, cos, tan: once
            out = jax.eval_shape(lambda *a, f=f: jnp.asarray(f(*a)), *([spec] * len(syms)))
        except Exception as err:  # any failure of the printer or of the trace is the user's input
            raise _CompileError(i, f"{type(err).__name__}: {err}") from None
        if out.shape != () or jnp.issubdtype(out.dtype, jnp.complexfloating):
            raise _CompileError(i, f"it gives {out.dtype} of shape {out.shape}")
        fns.append(f)
    entries = [portable_function(f) for f in fns]
    if any(e is None for e in entries):
        return _vector_function(tuple(fns), None)
    return rebuild(entries)  # type: ignore[arg-type]  # (identical entries: the same object)


def _vector_function(
    fns: tuple[Callable[..., Any], ...], entries: tuple[dict[str, Any], ...] | None
) -> Callable[..., jnp.ndarray]:
    """The vector function of :func:`to_jax` over the scalar functions ``fns`` (eq. (1)'s f, g,
    the basis φ, ...); ``entries``: their :func:`portable_function` records (``None``: not
    portable), kept as ``fn.portable`` for the expression cache."""

    def fn(*args: jnp.ndarray) -> jnp.ndarray:
        ref = jnp.asarray(args[0]) if args else jnp.asarray(0.0)
        vals = [jnp.asarray(f(*args), dtype=jnp.float64) for f in fns]
        return jnp.stack([jnp.broadcast_to(v, ref.shape) for v in vals])

    fn.portable = entries  # type: ignore[attr-defined]
    return fn


# ---------------------------------------------------------------------------------------------
# the expression cache: lambdify's functions without sympy
#
# A function of sympy.lambdify is Python source that sympy compiles and executes in a namespace
# of the printer's module ("jax": jax.numpy's names); the function reads from that namespace only
# the global names of its code. :func:`portable_function` records the source and, for each of
# those names, where the object comes from (a module and an attribute, checked to be the very
# object); :func:`rebuild` compiles the same source in a namespace of the same objects. The
# function it gives has the same code, constants and globals (checked, also by the export
# cache's fingerprint), so it traces to the same program: the same numbers bit for bit.

_counter = itertools.count()


def _reference(name: str, value: Any) -> list[Any] | None:
    """Where the global ``name`` of a lambdified function comes from, ``None`` if unknown."""
    if type(value) in (int, float):
        return ["value", type(value).__name__, value]
    if isinstance(value, types.ModuleType):
        return ["module", value.__name__] if sys.modules.get(value.__name__) is value else None
    module_of = getattr(value, "__module__", None)
    candidates: list[tuple[Any, Any]] = [("jax.numpy", name), (module_of, name)]
    candidates.append((module_of, getattr(value, "__qualname__", None)))
    for module, attr in candidates:
        if not isinstance(module, str) or not isinstance(attr, str) or "." in attr:
            continue
        try:
            found = getattr(importlib.import_module(module), attr, None)
        except ImportError:
            continue
        if found is value:
            return ["attr", module, attr]
    return None


def _resolve(ref: list[Any]) -> Any:
    kind = ref[0]
    if kind == "value":
        if ref[1] == "int" and type(ref[2]) is int:
            return ref[2]
        if ref[1] == "float" and type(ref[2]) in (int, float):
            return float(ref[2])
        raise ValueError(f"a constant of the wrong type: {ref!r}")
    if kind == "module":
        return importlib.import_module(ref[1])
    if kind == "attr":
        module = importlib.import_module(ref[1])
        if not hasattr(module, ref[2]):
            raise ValueError(f"{ref[1]} has no {ref[2]}")
        return getattr(module, ref[2])
    raise ValueError(f"unknown reference {ref!r}")


def _global_names(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            names |= _global_names(c)
    return names


def _compile_source(entry: Mapping[str, Any]) -> Callable[..., Any]:
    """The function of a :func:`portable_function` record, compiled and executed afresh."""
    if set(entry) != {"name", "source", "globals"}:
        raise ValueError("not an expression record")
    name, src, refs = entry["name"], entry["source"], entry["globals"]
    if not isinstance(name, str) or not isinstance(src, str) or not isinstance(refs, dict):
        raise ValueError("not an expression record")
    namespace = {key: _resolve(ref) for key, ref in refs.items()}
    filename = f"<esorl-expression-{next(_counter)}>"
    local: dict[str, Any] = {}
    exec(compile(src, filename, "exec"), namespace, local)  # noqa: S102 (our own cache entry)
    linecache.cache[filename] = (len(src), None, src.splitlines(True), filename)
    fn = local[name]
    if not isinstance(fn, types.FunctionType):
        raise ValueError("the record does not define a function")
    return fn


def _same_function(a: Callable[..., Any], b: Callable[..., Any]) -> bool:
    """Same code, constants, names and globals read (by the export cache's fingerprint too)."""
    from esorl._base.export_cache import Unkeyable, fingerprint

    ca, cb = a.__code__, b.__code__  # type: ignore[attr-defined]
    same = (ca.co_code, ca.co_consts, ca.co_names, ca.co_varnames) == (
        cb.co_code, cb.co_consts, cb.co_names, cb.co_varnames,
    )  # fmt: skip
    if not same:
        return False
    try:
        return fingerprint(a) == fingerprint(b)
    except Unkeyable:
        return False


def portable_function(f: Callable[..., Any]) -> dict[str, Any] | None:
    """A record of a function of :func:`sympy.lambdify` that :func:`rebuild` turns into the same
    function without sympy (``None`` where that cannot be shown: then it is not cached)."""
    code = getattr(f, "__code__", None)
    if code is None or f.__closure__ or f.__defaults__ or f.__kwdefaults__:  # type: ignore[attr-defined]
        return None
    src = "".join(linecache.getlines(code.co_filename))  # lambdify registers its source there
    if not src:
        return None
    g = f.__globals__  # type: ignore[attr-defined]
    refs = {}
    for name in sorted(_global_names(code)):
        if name in g:
            ref = _reference(name, g[name])
            if ref is None:
                return None
            refs[name] = ref
    entry = {"name": f.__name__, "source": src, "globals": refs}
    try:
        again = _compile_source(entry)
    except Exception:  # noqa: BLE001 (anything: not portable)
        return None
    if "__name__" in g or not _same_function(f, again):
        return None
    return entry


def rebuild(entries: Sequence[Mapping[str, Any]]) -> Callable[..., jnp.ndarray]:
    """The vector function of :func:`to_jax` from the :func:`portable_function` records of its
    scalar functions, without sympy. Identical records give the identical function object (as
    :func:`to_jax` does for identical expressions; the last 512 kept), in this process.

    Raises ``ValueError`` (or another exception) for a record that does not rebuild.
    """
    return _rebuild(json.dumps(list(entries), sort_keys=True))


@functools.lru_cache(maxsize=512)
def _rebuild(records: str) -> Callable[..., jnp.ndarray]:
    entries = tuple(json.loads(records))
    return _vector_function(tuple(_compile_source(e) for e in entries), entries)


def cache_key(payload: Any) -> str | None:
    """The expression cache's key of ``payload`` (the expression fields of an experiment file):
    a SHA-256 digest of it (as JSON), esorl's source and the versions of Python, jax, jaxlib,
    sympy and numpy. ``None`` when ``payload`` is not JSON (a TOML date): not cached."""
    from esorl._base.export_cache import source_digest

    try:
        text = json.dumps(payload, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError):
        return None
    versions = [sys.version]
    for package in ("jax", "jaxlib", "sympy", "numpy"):
        try:
            versions.append(f"{package}={importlib.metadata.version(package)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{package}=?")
    h = hashlib.sha256(b"ESORL-EXPRESSIONS-1\n")
    h.update(f"{source_digest()};{';'.join(versions)};".encode())
    h.update(text.encode())
    return h.hexdigest()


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
