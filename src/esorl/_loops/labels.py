"""Text of the figures: basis functions' names typeset (``"x1**2*x2"`` -> ``"x₁²x₂"``) and user
text made safe for matplotlib.

Unicode sub- and superscripts where they can write a name (no math text to lay out: math text
costs matplotlib a parse per string, the figures stay cheap), matplotlib math text where they
cannot. Imported by :mod:`esorl._loops.plots` and :mod:`esorl._loops.paper_figures`; no
matplotlib here.
"""

from __future__ import annotations

import re
from typing import Any

from esorl._base import validate as V


def safe_text(text: str) -> str:
    """User text (an experiment's name, a basis name) as matplotlib draws it: as given when it is
    plain text or valid math text, with every ``$`` escaped otherwise (no figure is lost to a
    mathtext error)."""
    return text if V.text_problem(text) is None else text.replace("$", r"\$")


_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?)|([A-Za-z_]\w*)|(\*\*|[-+*/(),^]))")
_INDEXED = re.compile(r"([A-Za-z]+?)_?(\d+)$")
_GREEK = {"alpha": "α", "beta": "β", "gamma": "γ", "delta": "δ", "theta": "θ", "mu": "μ",
          "rho": "ρ", "phi": "φ", "psi": "ψ", "omega": "ω"}  # fmt: skip
_SUP = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
_SUB = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
_TEX_FUNCTIONS = {"sin", "cos", "tan", "exp", "log", "sinh", "cosh", "tanh"}

Node = tuple[Any, ...]


def math_label(name: str) -> str:
    """A basis function's name as a reader writes it: ``"x1**2*x2"`` -> ``"x₁²x₂"``.

    A name written as an expression (the TOML's default ``basis_names``) in x1..xn, numbers,
    ``+ - * / ** ( )`` and functions is typeset with Unicode sub- and superscripts (no math text
    to lay out: figures stay cheap), or as matplotlib math text where Unicode cannot write it (a
    power that is not a whole number: ``"x1**(1/2)"`` -> ``"$x_{1}^{(1/2)}$"``). A name with its
    own ``$``, or any other text, is drawn as given (:func:`safe_text`).
    """
    if "$" in name:
        return safe_text(name)
    tokens = _tokens(name)
    try:
        if tokens is None:
            raise ValueError(name)
        tree, rest = _expr(tokens)
        if rest:
            raise ValueError(rest[0])
    except (IndexError, ValueError):
        return safe_text(name)
    try:
        return _unicode(tree)
    except ValueError:  # a power Unicode cannot write
        return f"${_tex(tree)}$"


def _tokens(text: str) -> list[str] | None:
    out, pos = [], 0
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            return None
        out.append(m.group(m.lastindex or 0))
        pos = m.end()
    return out or None


def _expr(tok: list[str]) -> tuple[Node, list[str]]:
    """``("seq", [operand, op, operand, ...])`` down to a closing parenthesis, a comma or the
    end; operands alternate with operators (a leading sign is allowed)."""
    parts: list[Any] = []
    operand = False  # the last part was an operand: the next must be an operator
    while tok and tok[0] not in (")", ","):
        t = tok.pop(0)
        if t in ("+", "-"):
            parts.append(t)
            operand = False
        elif t in ("*", "/") and operand:
            parts.append(t)
            operand = False
        elif t not in ("*", "/", "**", "^") and not operand:
            tok.insert(0, t)
            parts.append(_power(tok))
            operand = True
        else:
            raise ValueError(t)  # two operands or two operators in a row: not an expression
    if not operand:
        raise ValueError("empty or unfinished")
    return ("seq", parts), tok


def _power(tok: list[str]) -> Node:
    base = _atom(tok)
    if tok and tok[0] in ("**", "^"):
        tok.pop(0)
        sign = tok.pop(0) if tok and tok[0] == "-" else ""
        return ("pow", base, sign, _atom(tok))
    return base


def _atom(tok: list[str]) -> Node:
    t = tok.pop(0)
    if t == "(":
        inner, _ = _expr(tok)
        if tok.pop(0) != ")":
            raise ValueError("unbalanced")
        return ("paren", inner)
    if t[0].isdigit():
        return ("num", t)
    if not (t[0].isalpha() or t[0] == "_"):
        raise ValueError(t)
    if tok and tok[0] == "(":  # a function call
        tok.pop(0)
        args = [_expr(tok)[0]]
        while tok[0] == ",":
            tok.pop(0)
            args.append(_expr(tok)[0])
        if tok.pop(0) != ")":
            raise ValueError("unbalanced")
        return ("call", t, args)
    m = _INDEXED.match(t)
    return ("var", m.group(1), m.group(2)) if m else ("var", t, "")


def _unicode(node: Node) -> str:
    kind = node[0]
    if kind == "seq":
        out, times = "", False
        for p in node[1]:
            if p in ("+", "-"):
                sign = "−" if p == "-" else "+"
                out += f" {sign} " if out else sign.replace("+", "")
            elif p == "/":
                out += "/"
            elif p == "*":
                times = True
                continue
            else:
                text = _unicode(p)
                digits = times and out[-1:] in "0123456789" and text[:1] in "0123456789"
                out += ("·" if digits else "") + text  # factors side by side: x₁x₂, 2x₁
            times = False
        return out
    if kind == "num":
        return node[1]
    if kind == "var":
        head = _GREEK.get(node[1], node[1])
        return head + node[2].translate(_SUB)
    if kind == "paren":
        return f"({_unicode(node[1])})"
    if kind == "call":
        return f"{node[1]}({', '.join(_unicode(a) for a in node[2])})"
    _, base, sign, exp = node  # pow
    if exp[0] != "num" or not exp[1].isdigit():
        raise ValueError("not a whole power")
    return _unicode(base) + (sign + exp[1]).translate(_SUP)


def _tex(node: Node) -> str:
    kind = node[0]
    if kind == "seq":
        ops = {"+": " + ", "-": " - ", "*": r"\,", "/": "/"}
        return "".join(ops[p] if isinstance(p, str) else _tex(p) for p in node[1]).lstrip()
    if kind == "num":
        return node[1]
    if kind == "var":
        head = f"\\{node[1]}" if node[1] in _GREEK else node[1]
        head = head if len(node[1]) == 1 or node[1] in _GREEK else rf"\mathrm{{{head}}}"
        return f"{head}_{{{node[2]}}}" if node[2] else head
    if kind == "paren":
        return f"({_tex(node[1])})"
    if kind == "call":
        head = f"\\{node[1]}" if node[1] in _TEX_FUNCTIONS else rf"\mathrm{{{node[1]}}}"
        return f"{head}({', '.join(_tex(a) for a in node[2])})"
    _, base, sign, exp = node  # pow
    b = _tex(base)
    return f"{{{b}}}^{{{sign}{_tex(exp)}}}" if "^" in b else f"{b}^{{{sign}{_tex(exp)}}}"


def x_label(i: int) -> str:
    """``x`` with the subscript i + 1 (Unicode: no math text to lay out)."""
    return "x" + str(i + 1).translate(_SUB)
