"""The one validator: every check of user input goes through these functions.

Each raises :class:`~esorl.ConfigError` with a message of the form
``"<parameter>: got <value>; expected <what>"`` so that the user can find the offending entry.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from esorl._base.errors import ConfigError


def _show(value: Any) -> str:
    if isinstance(value, np.ndarray):
        if value.size <= 50:
            return repr(np.round(value, 6).tolist())
        return np.array2string(value, precision=6, threshold=20).replace("\n", "")
    text = repr(value)
    return text if len(text) <= 200 else text[:197] + "..."


def fail(name: str, value: Any, expected: str) -> ConfigError:
    """Build the standard error for parameter ``name`` (raise the returned object)."""
    return ConfigError(f"{name}: got {_show(value)}; expected {expected}")


@contextmanager
def context(prefix: str) -> Iterator[None]:
    """Prefix the parameter names of errors raised inside the block (``[observer] L: ...``).

    A message that already starts with a table (``[initial] xhat: ...`` from a nested context,
    ``[plant]: missing required key ...``) keeps it: the innermost table is the one that holds
    the key. A parameter named after the table is not named twice (``nominal.g0`` in
    ``[nominal]`` reads ``[nominal] g0: ...``).
    """
    try:
        yield
    except ConfigError as err:
        msg = str(err)
        if msg.startswith("["):
            raise
        table = prefix.strip("[] ") + "."
        if prefix.startswith("[") and msg.startswith(table):
            msg = msg[len(table) :]
        raise type(err)(f"{prefix} {msg}") from err


def scalar(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = True,
    high_open: bool = True,
    integer: bool = False,
) -> float:
    """A finite real number, optionally inside an interval (open ends by default).

    Only numbers are numbers: a bool (``true``), a string (``"1e-6"``) or anything else that is
    not an int, a float or a 0-d numeric array is rejected, never converted.
    """
    v = number(name, value)
    if not np.isfinite(v):
        raise fail(name, value, "a finite real number")
    if integer and v != int(v):
        raise fail(name, value, "a whole number")
    if low is not None and (v < low or (low_open and v == low)):
        raise fail(name, value, interval(low, high, low_open, high_open, integer))
    if high is not None and (v > high or (high_open and v == high)):
        raise fail(name, value, interval(low, high, low_open, high_open, integer))
    return v


def number(name: str, value: Any) -> float:
    """``value`` as a float (inf and nan kept), if it is a number: an int or a float (not a bool),
    or a 0-d array of a real numeric dtype; a string, a bool or a sequence is rejected."""
    if isinstance(value, bool | np.bool_):
        raise fail(name, value, "a real number (not true/false)")
    if isinstance(value, int):
        try:
            return float(value)
        except OverflowError:
            raise fail(name, value, "a real number of magnitude < 1.8e308") from None
    if isinstance(value, float | np.integer | np.floating):
        return float(value)
    if isinstance(value, str | bytes):
        raise fail(name, value, "a real number (not a string)")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise fail(name, value, "a real number") from None
    if arr.dtype.kind not in "iuf":
        raise fail(name, value, "a real number")
    if arr.shape != ():
        raise fail(name, value, "a single real number")
    return float(arr)


def numeric_array(name: str, value: Any, expected: str) -> np.ndarray:
    """``value`` as a float array if every entry is a number (no bool, no string), else the error
    ``expected`` (a ragged list is rejected too)."""
    if isinstance(value, str | bytes | bool | np.bool_):
        raise fail(name, value, expected)
    stack = [value]
    while stack:  # NumPy reads [True, 1.5] as [1.0, 1.5]: look at the items of nested lists
        item = stack.pop()
        if isinstance(item, list | tuple):
            stack.extend(item)
        elif isinstance(item, str | bytes | bool | np.bool_):
            raise fail(name, value, expected)
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise fail(name, value, expected) from None
    if raw.dtype.kind not in "iuf":
        raise fail(name, value, expected)
    return raw.astype(float)


def interval(
    low: float | None, high: float | None, low_open: bool, high_open: bool, integer: bool = False
) -> str:
    """The interval in words: ``a number > 0``, ``a whole number >= 1``, ``a number in (0, 1)``."""
    what = "a whole number" if integer else "a number"

    def _num(v: float) -> str:  # whole-number bounds up to 10 digits written out (4294967295)
        return f"{int(v)}" if integer and v == int(v) and abs(v) < 1e10 else f"{v:g}"

    if low is None and high is None:
        return what
    if high is None:
        assert low is not None
        return f"{what} {'>' if low_open else '>='} {_num(low)}"
    if low is None:
        return f"{what} {'<' if high_open else '<='} {_num(high)}"
    assert low is not None
    lb = "(" if low_open else "["
    hb = ")" if high_open else "]"
    return f"{what} in {lb}{_num(low)}, {_num(high)}{hb}"


def positive(name: str, value: Any) -> float:
    """A finite number > 0."""
    return scalar(name, value, low=0.0)


def vector(
    name: str,
    value: Any,
    length: int | None = None,
    *,
    what: str = "",
    allow_inf: bool = False,
) -> np.ndarray:
    """A 1-D float vector of the given length (a scalar is not accepted)."""
    arr = numeric_array(name, value, f"a list of {length or ''} numbers".replace("  ", " "))
    if arr.ndim != 1 or (length is not None and arr.shape[0] != length):
        exp = f"a vector of length {length}" if length is not None else "a 1-D vector"
        if what:
            exp += f" ({what})"
        raise fail(name, value, exp)
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        raise fail(name, value, "finite numbers")
    return arr


def matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    """A float matrix of the given shape."""
    arr = numeric_array(name, value, f"a {shape[0]}x{shape[1]} matrix of numbers")
    if arr.shape != shape:
        raise fail(name, value, f"a {shape[0]}x{shape[1]} matrix (got shape {arr.shape})")
    if not np.isfinite(arr).all():
        raise fail(name, value, "finite numbers")
    return arr


def positive_definite(name: str, value: np.ndarray) -> np.ndarray:
    """A symmetric positive-definite matrix."""
    if not np.allclose(value, value.T, rtol=1e-10, atol=1e-12):
        raise fail(name, value, "a symmetric matrix")
    eig = np.linalg.eigvalsh(value)
    if eig.min() <= 0:
        raise fail(name, value, f"a positive-definite matrix (smallest eigenvalue {eig.min():.3g})")
    return value


def text_problem(value: str) -> str | None:
    """Why matplotlib cannot draw ``value`` as a title or legend entry, or None when it can.

    Text without an unescaped ``$`` is plain text; text with one must be valid math text on its own
    (balanced ``$...$`` that matplotlib's mathtext parser accepts), so that it stays valid inside a
    label that has math text of its own.
    """
    dollars = value.count("$") - value.count(r"\$")
    if dollars == 0:
        return None
    if dollars % 2:
        return r"an unbalanced '$' (write \$ for a dollar sign)"
    from matplotlib.mathtext import MathTextParser  # heavy: only for text with math in it

    try:
        MathTextParser("path").parse(value)
    except (ValueError, RuntimeError) as err:
        return "math text that matplotlib cannot parse (" + " ".join(str(err).split())[:120] + ")"
    return None


def label(name: str, value: Any, max_length: int = 200) -> str:
    """A name drawn in figures (experiment ``name``, ``basis_names``): a non-empty string of at
    most ``max_length`` printable characters that matplotlib can draw (:func:`text_problem`)."""
    if not isinstance(value, str) or not value.strip():
        raise fail(name, value, "a non-empty string")
    if len(value) > max_length or any(ord(c) < 32 for c in value):
        raise fail(name, value, f"text of at most {max_length} printable characters")
    problem = text_problem(value)
    if problem is not None:
        raise fail(name, value, f"text matplotlib can draw, not {problem}")
    return value


def callable_(name: str, value: Any) -> Callable[..., Any]:
    if not callable(value):
        raise fail(name, value, "a callable")
    return value


def keys(table: str, given: dict[str, Any], allowed: Sequence[str]) -> None:
    """Reject unknown keys of a TOML table, naming the closest known key."""
    import difflib

    for key in given:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(
                f"{table}: unknown key '{key}'{hint}; expected one of: {', '.join(allowed)}"
            )


def required(table: str, given: dict[str, Any], key: str) -> Any:
    if key not in given:
        raise ConfigError(f"{table}: missing required key '{key}'")
    return given[key]
