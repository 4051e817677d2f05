"""Expressions are parsed from a whitelist, never evaluated as Python."""

import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

from esorl import ExpressionError
from esorl._base.expressions import parse, to_jax

SYMS = ["x1", "x2", "z1", "w", "t"]


def test_arithmetic_and_whitelisted_functions_parse_to_sympy():
    e = parse("-x1 - 2.5*x2 + w + z1**2 + 0.5*(x1 + x2)*(cos(2*x1) + 2)**2", SYMS, name="f")
    x1, x2, z1, w = (sp.Symbol(s, real=True) for s in ("x1", "x2", "z1", "w"))
    want = -x1 - 2.5 * x2 + w + z1**2 + 0.5 * (x1 + x2) * (sp.cos(2 * x1) + 2) ** 2
    assert sp.simplify(e - want) == 0


def test_compiled_expression_matches_numpy():
    e = parse("sqrt(abs(x1)) + tanh(x2) * exp(-t) + sin(pi*w)", SYMS, name="f")
    fn = to_jax([e], SYMS)
    args = [0.3, -1.2, 0.0, 0.25, 2.0]
    want = np.sqrt(0.3) + np.tanh(-1.2) * np.exp(-2.0) + np.sin(np.pi * 0.25)
    assert np.isclose(float(fn(*map(jnp.asarray, args))[0]), want)


def test_constants_compile_to_float_arrays():
    fn = to_jax([parse("10", ["x1"], name="g0")], ["x1"])
    out = fn(jnp.asarray(1.0))
    assert out.dtype == jnp.float64 and out.shape == (1,) and float(out[0]) == 10.0


@pytest.mark.parametrize(
    ("text", "what"),
    [
        ("x3 + 1", "the symbol 'x3'"),
        ("__import__('os').system('true')", "the construct '__import__"),
        ("__import__('os')", "the function '__import__'"),
        ("x1.real", "the construct 'x1.real'"),
        ("(lambda a: a)(x1)", "the function"),
        ("[x1 for x1 in range(3)]", "the construct"),
        ("x1 if x2 else 0", "the construct"),
        ("open('f')", "the function 'open'"),
        ("'text'", "the constant"),
        ("x1 < x2", "the construct"),
    ],
)
def test_unknown_symbols_and_python_constructs_are_rejected(text, what):
    with pytest.raises(ExpressionError, match=r"\[plant\] f: got .*" + what.replace("(", r"\(")):
        parse(text, SYMS, name="[plant] f")


def test_syntax_errors_name_the_parameter():
    with pytest.raises(ExpressionError, match=r"g0: got 'cos\(2\*x1'; expected a valid expression"):
        parse("cos(2*x1", ["x1", "x2"], name="g0")


def test_the_error_lists_what_is_allowed():
    with pytest.raises(ExpressionError, match=r"the symbols x1, x2.*functions sin, cos"):
        parse("y + 1", ["x1", "x2"], name="Q")
