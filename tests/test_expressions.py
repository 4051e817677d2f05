"""Expressions are parsed from a whitelist, never evaluated as Python."""

import re
import time
import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

from esorl import ConfigError, ExpressionError, load_experiment
from esorl._base.expressions import parse, to_jax

ROOT = Path(__file__).resolve().parents[1]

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


# --- issue 13, "Expressions": constants folded safely, bounded size, errors that name the key ---
TAIL = "expected constants that are finite real numbers of magnitude <= 1e+300"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("x1/0", "'x1/0' divides by zero"),
        ("1/(1-1)", "'1/(1-1)' divides by zero"),
        ("log(0)", "'log(0)' is infinite (log(0))"),
        ("9**9**9", "'9**9**9' is too large"),
        ("10**5000", "'10**5000' is too large"),
        ("exp(1000)", "'exp(1000)' is too large"),
        ("x1 + 1e400", "'1e400' is not finite"),
        ("sqrt(-1)", "'sqrt(-1)' is undefined (outside the function's domain)"),
        ("(-8)**(1/3)", "'(-8)**(1/3)' is not a real number"),
        ("0**-1", "'0**-1' divides by zero"),
    ],
)
def test_constants_are_folded_in_floats_and_bad_ones_rejected(text, problem):
    """The issue: KeyError 'ComplexInfinity' from the JAX printer, a hang at 100 % CPU (sympy
    evaluating 9**9**9 exactly), the 4300-digit ValueError. Each is now a ConfigError."""
    msg = f"g0: got {text!r}; {problem}; {TAIL}"
    with pytest.raises(ExpressionError, match="^" + re.escape(msg) + "$"):
        parse(text, ["x1", "x2"], name="g0")


def test_9_to_the_9_to_the_9_in_a_basis_does_not_hang():
    start = time.perf_counter()
    with pytest.raises(ExpressionError, match=re.escape("'9**9**9' is too large")):
        parse("x1**2 + 9**9**9", ["x1", "x2"], name="basis[0]")
    assert time.perf_counter() - start < 5.0  # exact evaluation would take hours


def test_what_sympy_makes_infinite_is_rejected_too():
    """tan(pi/2) folds to 1.6e16 in floats but sympy makes it zoo; x1 - x1 cancels to 0."""
    with pytest.raises(ExpressionError, match=re.escape("the expression is infinite")):
        parse("tan(pi/2)", ["x1"], name="f0")
    with pytest.raises(ExpressionError, match=re.escape("the expression is infinite")):
        parse("1/(x1 - x1)", ["x1"], name="f0")


def test_huge_exponents_of_a_state_are_rejected():
    with pytest.raises(
        ExpressionError,
        match=re.escape("'(x1 + x2)**100000' has an exponent larger than 100 in magnitude"),
    ):
        parse("(x1 + x2)**100000", ["x1", "x2"], name="basis[0]")


def test_a_3000_term_sum_and_5000_nested_minus_signs_are_rejected():
    """The issue: RecursionError. A long sum is folded in a loop (no recursion), its size bounded."""
    with pytest.raises(ExpressionError) as err:
        parse("+".join(["x1"] * 3000), ["x1"], name="f0")
    assert str(err.value).startswith("f0: got 'x1+x1+")
    assert re.search(
        r"expected an expression (of at most 2000 terms|nested at most 100)", str(err.value)
    )
    with pytest.raises(ExpressionError) as err:
        parse("-" * 5000 + "x1", ["x1"], name="f0")
    assert str(err.value).startswith("f0: got '-----")
    assert str(err.value).endswith(
        "...; expected an expression nested at most 100 deep (Python's parser ran out of depth)"
    )
    with pytest.raises(
        ExpressionError, match=re.escape("expected an expression nested at most 100 deep")
    ):
        parse("-" * 150 + "x1", ["x1"], name="f0")
    with pytest.raises(
        ExpressionError,
        match=re.escape("(20000 characters); expected an expression of at most 10000"),
    ):
        parse("1" * 20000, ["x1"], name="f0")


def test_a_long_sum_under_the_bounds_is_the_same_expression():
    """A 300-term sum (1500 nodes; depth 3 as a chain) parses, equal to sympy's own sum, without
    recursion (Python's limit is 1000 frames)."""
    e = parse(" + ".join(f"{k}*x1**{k % 7}" for k in range(1, 301)), ["x1"], name="f0")
    x1 = sp.Symbol("x1", real=True)
    assert sp.expand(e - sum(k * x1 ** (k % 7) for k in range(1, 301))) == 0


def test_every_failure_of_the_jax_step_names_the_key():
    """sympy's lambdify has no JAX printer for some expressions: the error names the key."""
    with pytest.raises(ExpressionError, match=r"^basis\[1\]: got 'zoo'; expected an expression"):
        to_jax([sp.Symbol("x1", real=True), sp.zoo], ["x1"], ["basis[0]", "basis[1]"])


def test_sqrt_of_minus_one_in_g0_names_g0_not_f0():
    cfg = tomllib.loads((ROOT / "examples/example1.toml").read_text())
    cfg["nominal"]["g0"] = "sqrt(-1)"
    msg = f"[nominal] g0: got 'sqrt(-1)'; 'sqrt(-1)' is undefined (outside the function's domain); {TAIL}"
    with pytest.raises(ConfigError, match="^" + re.escape(msg) + "$"):
        load_experiment(cfg)


@pytest.mark.parametrize(
    ("table", "key", "text", "problem"),
    [
        ("nominal", "f0", "x1/0", "'x1/0' divides by zero"),
        ("plant", "f", "1/(1-1)", "'1/(1-1)' divides by zero"),
        ("plant", "disturbance", "log(0)", "'log(0)' is infinite (log(0))"),
        ("learning", "basis", "10**5000", "'10**5000' is too large"),
    ],
)
def test_the_toml_error_names_the_table_and_key(table, key, text, problem):
    cfg = tomllib.loads((ROOT / "examples/example1.toml").read_text())
    shown = key
    if key == "basis":
        cfg[table][key] = ["x1**2", "x1*x2", f"x2**2 + {text}"]
        shown, text = "basis[2]", f"x2**2 + {text}"
    else:
        cfg[table][key] = text
    msg = f"[{table}] {shown}: got {text!r}; {problem}; {TAIL}"
    with pytest.raises(ConfigError, match="^" + re.escape(msg) + "$"):
        load_experiment(cfg)
